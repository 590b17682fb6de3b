//! The Adam / AdamW update of one parameter in two passes over its memory
//! and libtorch's square root between them, for contiguous f32 tensors on
//! the CPU: the same per-element arithmetic as the op-by-op update of
//! [`crate::optim`] (the libtorch kernels it calls, in the same order and
//! with the same roundings), so the two give the same bits;
//! `optim_tests.rs` holds them to that.
//!
//! The op-by-op update reads the parameter's size 17 times and writes it 11
//! times (each libtorch op is a pass, six of them allocate a temporary);
//! this reads it 8 times and writes it 5, into one scratch buffer, on the
//! calling thread (memory-bound work; a second thread of ours would compete
//! with libtorch's OpenMP threads, which spin for a while after each of its
//! ops, and was slower on two cores than one). Per element, the scalars
//! rounded to f32 as libtorch rounds a `Scalar` for an f32 tensor, fma where
//! libtorch's kernels fuse (its `lerp_` and `addcmul_`, found by comparing
//! them with both forms and held by that test), and the square root
//! libtorch's own: its f32 `sqrt` on the CPU is not always the correctly
//! rounded root (`f32::sqrt`); about one value in six differed in the last
//! bit when this was written:
//!
//! ```text
//! pass 1   AdamW: θ ← θ·(1 − η·λ)         Adam: g ← g + (θ·λ)
//!          m ← fma(1 − β₁, g − m, m)                  (lerp_, weight < 0.5)
//!          v ← fma(g·(1 − β₂), g, v·β₂)                (mul_, addcmul_)
//! libtorch r ← sqrt(v)
//! pass 2   θ ← θ + (m·(−η/(1 − β₁ᵗ))) / (r / √(1 − β₂ᵗ) + ε)   (div, add_, addcdiv_)
//! ```
#![allow(unsafe_code)]

use tch::{Device, Kind, Tensor};

use crate::Result;

/// The per-step scalars of one parameter's update, as f32.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Scalars {
    /// AdamW's factor 1 − η·λ on θ (`None`: Adam, or λ = 0).
    pub decoupled: Option<f32>,
    /// Adam's λ added to the gradient as θ·λ (`None`: AdamW, or λ = 0).
    pub l2: Option<f32>,
    /// 1 − β₁, the lerp weight.
    pub one_minus_beta1: f32,
    /// β₂.
    pub beta2: f32,
    /// 1 − β₂.
    pub one_minus_beta2: f32,
    /// √(1 − β₂ᵗ).
    pub bias_correction2_sqrt: f32,
    /// ε.
    pub eps: f32,
    /// −η / (1 − β₁ᵗ).
    pub neg_step_size: f32,
}

/// Whether the fused passes apply: every tensor f32, contiguous, on the
/// CPU, with the parameter's element count.
pub(crate) fn applies(param: &Tensor, grad: &Tensor, m: &Tensor, v: &Tensor) -> bool {
    let n = param.numel();
    n > 0
        && hardware_fma()
        && [param, grad, m, v].iter().all(|t| {
            t.device() == Device::Cpu
                && t.kind() == Kind::Float
                && t.is_contiguous()
                && t.numel() == n
        })
}

/// One update of `param` and its moments in place. The caller checked
/// [`applies`]; the four tensors are distinct allocations (the parameter,
/// its `.grad` and the optimiser's own moments); `scratch` is a contiguous
/// f32 CPU tensor of at least the parameter's element count, none of them.
/// The parameter's version counter is bumped as an in-place op bumps it
/// (autograd sees the change).
pub(crate) fn step(
    param: &Tensor,
    grad: &Tensor,
    m: &Tensor,
    v: &Tensor,
    scratch: &Tensor,
    s: Scalars,
) -> Result<()> {
    let n = param.numel();
    let root = scratch.f_narrow(0, 0, n as i64)?;
    let ptrs = [param, grad, m, v, &root].map(|t| t.data_ptr() as usize);
    debug_assert!(
        ptrs.iter()
            .enumerate()
            .all(|(i, a)| ptrs[i + 1..].iter().all(|b| a != b)),
        "fused Adam: the tensors share memory"
    );
    // SAFETY (both passes): `applies` checked that the four tensors are
    // contiguous f32 CPU tensors of `n` elements and the caller that
    // `scratch` is one of at least `n`, so each pointer addresses `n` valid
    // f32s; they are distinct allocations, so no element is reached through
    // two slices, and the slices end with their block. Nothing else touches
    // these tensors during the step (the optimiser holds `&mut self`;
    // libtorch's sqrt runs between the passes, not during them).
    {
        let (p, g, m, v) = unsafe {
            (
                std::slice::from_raw_parts_mut(ptrs[0] as *mut f32, n),
                std::slice::from_raw_parts(ptrs[1] as *const f32, n),
                std::slice::from_raw_parts_mut(ptrs[2] as *mut f32, n),
                std::slice::from_raw_parts_mut(ptrs[3] as *mut f32, n),
            )
        };
        first(p, g, m, v, &s);
    }
    let _ = v.f_view([-1])?.f_sqrt_out(&root)?;
    {
        let (p, m, r) = unsafe {
            (
                std::slice::from_raw_parts_mut(ptrs[0] as *mut f32, n),
                std::slice::from_raw_parts(ptrs[2] as *const f32, n),
                std::slice::from_raw_parts(ptrs[4] as *const f32, n),
            )
        };
        second(p, m, r, &s);
    }
    // An in-place no-op on one element through libtorch bumps the version
    // counter the parameter and its views share, as the op-by-op update does.
    let _ = param.f_view([-1])?.f_narrow(0, 0, 1)?.f_mul_scalar_(1.0)?;
    Ok(())
}

/// Whether the CPU has a fused multiply-add instruction (x86-64: AVX2 and
/// FMA, detected at run time; AArch64 always). Without one `f32::mul_add`
/// is a software routine many times slower than the op-by-op update, so
/// the fused passes are not used.
fn hardware_fma() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
    }
    #[cfg(target_arch = "aarch64")]
    {
        true
    }
    #[cfg(not(any(target_arch = "x86_64", target_arch = "aarch64")))]
    {
        false
    }
}

/// Pass 1 on this CPU's vector unit.
fn first(p: &mut [f32], g: &[f32], m: &mut [f32], v: &mut [f32], s: &Scalars) {
    #[cfg(target_arch = "x86_64")]
    {
        #[target_feature(enable = "avx2,fma")]
        fn vectorised(p: &mut [f32], g: &[f32], m: &mut [f32], v: &mut [f32], s: &Scalars) {
            first_body(p, g, m, v, s)
        }
        // SAFETY: `applies` (via `hardware_fma`) checked that this CPU has
        // AVX2 and FMA before any pass runs.
        unsafe { vectorised(p, g, m, v, s) }
    }
    #[cfg(not(target_arch = "x86_64"))]
    first_body(p, g, m, v, s)
}

/// Pass 2 on this CPU's vector unit.
fn second(p: &mut [f32], m: &[f32], r: &[f32], s: &Scalars) {
    #[cfg(target_arch = "x86_64")]
    {
        #[target_feature(enable = "avx2,fma")]
        fn vectorised(p: &mut [f32], m: &[f32], r: &[f32], s: &Scalars) {
            second_body(p, m, r, s)
        }
        // SAFETY: as in `first`.
        unsafe { vectorised(p, m, r, s) }
    }
    #[cfg(not(target_arch = "x86_64"))]
    second_body(p, m, r, s)
}

/// Pass 1: the decay, the first and the second moment.
#[inline(always)]
fn first_body(p: &mut [f32], g: &[f32], m: &mut [f32], v: &mut [f32], s: &Scalars) {
    let (w1, b2, c2) = (s.one_minus_beta1, s.beta2, s.one_minus_beta2);
    let moments = |grad: f32, m: &mut f32, v: &mut f32| {
        *m = w1.mul_add(grad - *m, *m);
        *v = (grad * c2).mul_add(grad, *v * b2);
    };
    let it = p.iter_mut().zip(g).zip(m.iter_mut().zip(v.iter_mut()));
    match (s.decoupled, s.l2) {
        (Some(d), _) => it.for_each(|((p, &g), (m, v))| {
            *p *= d;
            moments(g, m, v)
        }),
        (None, Some(l)) => it.for_each(|((p, &g), (m, v))| moments(g + *p * l, m, v)),
        (None, None) => it.for_each(|((_, &g), (m, v))| moments(g, m, v)),
    }
}

/// Pass 2: the parameter from the first moment and the root of the second.
#[inline(always)]
fn second_body(p: &mut [f32], m: &[f32], r: &[f32], s: &Scalars) {
    let (bc2, eps, nss) = (s.bias_correction2_sqrt, s.eps, s.neg_step_size);
    for (p, (&m, &r)) in p.iter_mut().zip(m.iter().zip(r)) {
        *p += (m * nss) / (r / bc2 + eps);
    }
}
