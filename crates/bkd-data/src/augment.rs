//! Optional photometric augmentation of the camera image, as the reference
//! TCP's `img_aug` (Bench2DriveZoo `TCP/augment.py::hard`, imgaug), off by
//! default. Applied to the u8 256×900 image after the resize and before
//! normalisation, as upstream does.
//!
//! `hard(iteration)` applies each of eight operations with probability
//! `frequency = min(0.05 + it/200000, 1)`, in a random order: Gaussian blur
//! (σ ~ U(0, min(0.5 + 0.5·it/1e5, 1))), additive Gaussian noise (std ~
//! U(0, d) grey levels), coarse dropout (p ~ U(0, d), cells of 8–20 % of the
//! image side), pixel dropout (p ~ U(0, d)), add (U(±(10 + 10·it/1e5)) grey
//! levels), multiply (U(1 − 0.91·it/5e5, 1 + 2.5·it/2e5)), linear contrast
//! (α ~ U(1 ± 0.5·it/5e5), centre 127.5), grayscale (α ~ U(0, 1), BT.601
//! luma); `d = 0.198667 + (0.03856658 − 0.198667)/(1 + (it/196416.6)^1.863486)`;
//! colour operations act per channel with probability `min(it/1e6, 1)`.
//!
//! Differences, on purpose: upstream draws from imgaug's global RNG and its
//! `it` is a per-DataLoader-worker read counter / 32; here the draws come
//! from ChaCha8 seeded by (seed, epoch, sample index), so a run is
//! reproducible, and `it = (epoch·N + k) / reads_per_iteration`
//! (N = dataset size, k = sample index; set `reads_per_iteration` to
//! 32 × upstream's worker count to follow its ramp). `ramp = false` keeps
//! the strengths at `it = 0` (frequency 0.05, blur ≤ 0.5, add ±10, no
//! multiply/contrast change).

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};

/// Augmentation options (`[augment]` of `DataConfig`). Default: off.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AugmentConfig {
    /// Apply augmentation to training samples (default false).
    pub enabled: bool,
    /// Seed mixed with (epoch, sample index) (default 0).
    pub seed: u64,
    /// Let the strengths grow with training as upstream's `hard(it)` (default true).
    pub ramp: bool,
    /// Samples per `it` step of the ramp (default 32, upstream's divisor).
    pub reads_per_iteration: f64,
}

impl Default for AugmentConfig {
    fn default() -> Self {
        AugmentConfig {
            enabled: false,
            seed: 0,
            ramp: true,
            reads_per_iteration: 32.0,
        }
    }
}

impl AugmentConfig {
    /// Checks the values.
    pub fn validate(&self) -> Result<()> {
        if !(self.reads_per_iteration.is_finite() && self.reads_per_iteration > 0.0) {
            return Err(Error::Config(format!(
                "augment.reads_per_iteration = {} must be a finite number > 0",
                self.reads_per_iteration
            )));
        }
        Ok(())
    }
}

/// The strengths of `hard(it)`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Strengths {
    /// Probability of each operation.
    pub frequency: f64,
    /// Probability that a colour operation acts per channel.
    pub color: f64,
    /// Noise std / dropout probability bound `d`.
    pub dropout: f64,
    /// Blur σ bound.
    pub blur: f64,
    /// Add bound, grey levels.
    pub add: f64,
    /// Multiply range.
    pub multiply: (f64, f64),
    /// Contrast range.
    pub contrast: (f64, f64),
}

/// Upstream's `hard(image_iteration)` strengths at `it = image_iteration/32`.
pub fn strengths(it: f64) -> Strengths {
    Strengths {
        frequency: (0.05 + it / 200000.0).min(1.0),
        color: (it / 1_000_000.0).min(1.0),
        dropout: 0.198667 + (0.03856658 - 0.198667) / (1.0 + (it / 196416.6).powf(1.863486)),
        blur: (0.5 + 0.5 * it / 100000.0).min(1.0),
        add: 10.0 + 10.0 * it / 100000.0,
        multiply: (1.0 - 0.91 * it / 500000.0, 1.0 + 2.5 * it / 200000.0),
        contrast: (1.0 - 0.5 * it / 500000.0, 1.0 + 0.5 * it / 500000.0),
    }
}

fn seed_of(seed: u64, epoch: u64, k: u64) -> u64 {
    let mut z = seed
        ^ epoch.wrapping_add(1).wrapping_mul(0x9E37_79B9_7F4A_7C15)
        ^ k.wrapping_add(1).wrapping_mul(0xD1B5_4A32_D192_ED03);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

fn gauss(rng: &mut ChaCha8Rng) -> f64 {
    // Box–Muller.
    let u1: f64 = rng.r#gen::<f64>().max(1e-12);
    let u2: f64 = rng.r#gen();
    (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
}

/// Augments a planar CHW u8 image (`3 × h × w`) in place, deterministically
/// for `(cfg.seed, epoch, k)`; `n` is the dataset size (for the ramp).
pub fn augment(
    img: &mut [u8],
    h: usize,
    w: usize,
    cfg: &AugmentConfig,
    epoch: u64,
    k: u64,
    n: u64,
) {
    let plane = h * w;
    if img.len() != 3 * plane || plane == 0 {
        return;
    }
    let it = if cfg.ramp {
        (epoch as f64 * n as f64 + k as f64) / cfg.reads_per_iteration
    } else {
        0.0
    };
    let st = strengths(it);
    let mut rng = ChaCha8Rng::seed_from_u64(seed_of(cfg.seed, epoch, k));
    let mut ops: Vec<u8> = (0..8).collect();
    for i in (1..ops.len()).rev() {
        let j = rng.gen_range(0..=i);
        ops.swap(i, j);
    }
    let mut f: Vec<f32> = img.iter().map(|&v| v as f32).collect();
    for op in ops {
        if rng.r#gen::<f64>() >= st.frequency {
            continue;
        }
        let per_channel = rng.r#gen::<f64>() < st.color;
        match op {
            0 => {
                let sigma = rng.gen_range(0.0..=st.blur);
                blur(&mut f, h, w, sigma);
            }
            1 => {
                let scale = rng.gen_range(0.0..=st.dropout);
                if per_channel {
                    for v in f.iter_mut() {
                        *v += (gauss(&mut rng) * scale) as f32;
                    }
                } else {
                    for i in 0..plane {
                        let n = (gauss(&mut rng) * scale) as f32;
                        for c in 0..3 {
                            f[c * plane + i] += n;
                        }
                    }
                }
            }
            2 | 3 => {
                let p = rng.gen_range(0.0..=st.dropout);
                let (gh, gw) = if op == 2 {
                    let sp = rng.gen_range(0.08..=0.2);
                    (
                        ((h as f64 * sp).round() as usize).max(1),
                        ((w as f64 * sp).round() as usize).max(1),
                    )
                } else {
                    (h, w)
                };
                let chans = if per_channel { 3 } else { 1 };
                let masks: Vec<Vec<bool>> = (0..chans)
                    .map(|_| (0..gh * gw).map(|_| rng.r#gen::<f64>() < p).collect())
                    .collect();
                for c in 0..3 {
                    let m = &masks[c.min(chans - 1)];
                    for y in 0..h {
                        let gy = (y * gh / h).min(gh - 1);
                        for x in 0..w {
                            let gx = (x * gw / w).min(gw - 1);
                            if m[gy * gw + gx] {
                                f[c * plane + y * w + x] = 0.0;
                            }
                        }
                    }
                }
            }
            4..=6 => {
                let draw = |rng: &mut ChaCha8Rng| match op {
                    4 => rng.gen_range(-st.add..=st.add).round(),
                    5 => rng.gen_range(st.multiply.0..=st.multiply.1),
                    _ => rng.gen_range(st.contrast.0..=st.contrast.1),
                };
                let first = draw(&mut rng);
                let vals = if per_channel {
                    [first, draw(&mut rng), draw(&mut rng)]
                } else {
                    [first; 3]
                };
                for c in 0..3 {
                    let a = vals[c] as f32;
                    for v in &mut f[c * plane..(c + 1) * plane] {
                        *v = match op {
                            4 => *v + a,
                            5 => *v * a,
                            _ => 127.5 + a * (*v - 127.5),
                        };
                    }
                }
            }
            _ => {
                let alpha = rng.r#gen::<f32>();
                for i in 0..plane {
                    let g = 0.299 * f[i] + 0.587 * f[plane + i] + 0.114 * f[2 * plane + i];
                    for c in 0..3 {
                        let v = &mut f[c * plane + i];
                        *v = (1.0 - alpha) * *v + alpha * g;
                    }
                }
            }
        }
        for v in f.iter_mut() {
            *v = v.clamp(0.0, 255.0);
        }
    }
    for (o, v) in img.iter_mut().zip(&f) {
        *o = v.round().clamp(0.0, 255.0) as u8;
    }
}

/// Separable Gaussian blur of each channel plane (σ < 0.05: no change),
/// borders reflected.
fn blur(f: &mut [f32], h: usize, w: usize, sigma: f64) {
    if sigma < 0.05 {
        return;
    }
    let r = (3.0 * sigma).ceil() as isize;
    let mut k: Vec<f32> = (-r..=r)
        .map(|i| (-(i * i) as f64 / (2.0 * sigma * sigma)).exp() as f32)
        .collect();
    let s: f32 = k.iter().sum();
    k.iter_mut().for_each(|v| *v /= s);
    let refl = |i: isize, n: usize| -> usize {
        let n = n as isize;
        let mut i = i;
        while i < 0 || i >= n {
            i = if i < 0 { -i - 1 } else { 2 * n - i - 1 };
        }
        i as usize
    };
    let plane = h * w;
    let mut tmp = vec![0f32; plane];
    for c in 0..3 {
        let p = &mut f[c * plane..(c + 1) * plane];
        for y in 0..h {
            for x in 0..w {
                tmp[y * w + x] = k
                    .iter()
                    .enumerate()
                    .map(|(j, kv)| kv * p[y * w + refl(x as isize + j as isize - r, w)])
                    .sum();
            }
        }
        for y in 0..h {
            for x in 0..w {
                p[y * w + x] = k
                    .iter()
                    .enumerate()
                    .map(|(j, kv)| kv * tmp[refl(y as isize + j as isize - r, h) * w + x])
                    .sum();
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn img() -> Vec<u8> {
        (0..3 * 20 * 30).map(|i| ((i * 37) % 251) as u8).collect()
    }

    #[test]
    fn upstream_strengths_at_start() {
        let s = strengths(0.0);
        assert_eq!(s.frequency, 0.05);
        assert_eq!(s.color, 0.0);
        assert!((s.dropout - 0.03856658).abs() < 1e-9);
        assert_eq!((s.blur, s.add), (0.5, 10.0));
        assert_eq!(s.multiply, (1.0, 1.0));
        let s = strengths(200000.0);
        assert!((s.frequency - 1.0).abs() < 1e-12 && (s.multiply.1 - 3.5).abs() < 1e-12);
    }

    #[test]
    fn deterministic_and_varies() {
        let cfg = AugmentConfig {
            enabled: true,
            reads_per_iteration: 1.0,
            ..Default::default()
        };
        // Late in the ramp every operation fires.
        let (mut a, mut b, mut c) = (img(), img(), img());
        augment(&mut a, 20, 30, &cfg, 3, 7, 100_000);
        augment(&mut b, 20, 30, &cfg, 3, 7, 100_000);
        augment(&mut c, 20, 30, &cfg, 4, 7, 100_000);
        assert_eq!(a, b);
        assert_ne!(a, img());
        assert_ne!(a, c);
        // At it = 0 most samples are untouched (each op fires with p = 0.05).
        let cfg0 = AugmentConfig { ramp: false, ..cfg };
        let untouched = (0..200)
            .filter(|&k| {
                let mut x = img();
                augment(&mut x, 20, 30, &cfg0, 0, k, 10);
                x == img()
            })
            .count();
        assert!((110..=190).contains(&untouched), "{untouched}");
    }
}
