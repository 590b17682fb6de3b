//! The exact resize path against PyTorch itself: `F.interpolate(mode=
//! "bilinear", align_corners=False, antialias=False)` on the same u8 array
//! as float, truncated to u8, compared bit for bit (through
//! `bkd_testsupport::python_command()`, a Python with the linked torch).
//! And the fast path against the exact one on images with real structure.

use std::path::Path;

use bkd_data::fixtures::{ClipSpec, encode_jpeg, synthetic_image, write_clip};
use bkd_data::image::{
    CAMERAS, ImageConfig, ImagePath, Rgb, build_image_u8, decode_jpeg, mean_abs_diff, resize_u8,
};

const SCRIPT: &str = r#"
import sys, torch, torch.nn.functional as F
for job in open(sys.argv[1]).read().split():
    src, dst, h, w, oh, ow, layout = job.split(',')
    h, w, oh, ow = int(h), int(w), int(oh), int(ow)
    x = torch.frombuffer(bytearray(open(src, 'rb').read()), dtype=torch.uint8).reshape(h, w, 3)
    x = x.permute(2, 0, 1).unsqueeze(0).float()   # HWC memory (as from numpy)
    if layout == 'contiguous':
        x = x.contiguous()
    y = F.interpolate(x, size=(oh, ow), mode='bilinear', align_corners=False, antialias=False)
    open(dst, 'wb').write(bytes(y.to(torch.uint8).flatten().tolist()))
"#;

/// Runs PyTorch's resize on each `(image, out_h, out_w, layout)` in one
/// Python process; returns the u8 CHW results.
fn torch_resize(dir: &Path, jobs: &[(&Rgb, usize, usize, &str)]) -> Vec<Vec<u8>> {
    let mut list = String::new();
    for (k, (img, oh, ow, layout)) in jobs.iter().enumerate() {
        let src = dir.join(format!("src{k}.bin"));
        std::fs::write(&src, &img.data).unwrap();
        list += &format!(
            "{},{},{},{},{oh},{ow},{layout}\n",
            src.display(),
            dir.join(format!("dst{k}.bin")).display(),
            img.height,
            img.width
        );
    }
    let jobs_file = dir.join("jobs.txt");
    std::fs::write(&jobs_file, list).unwrap();
    let out = bkd_testsupport::python_command()
        .arg("-c")
        .arg(SCRIPT)
        .arg(&jobs_file)
        .output()
        .expect("python runs");
    assert!(
        out.status.success(),
        "python: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    (0..jobs.len())
        .map(|k| std::fs::read(dir.join(format!("dst{k}.bin"))).unwrap())
        .collect()
}

#[test]
fn exact_resize_is_bit_identical_to_pytorch() {
    let dir = tempfile::tempdir().unwrap();
    // (in h, in w, out h, out w, bytes allowed to differ): the real
    // 900×4000 → 256×900 and a smaller downscale must be bit-identical; so
    // must an upscale and odd ratios. One case with an upscaled edge row
    // differs in 1 byte of 5307 (libtorch's compiled FMA contraction
    // rounds one value just below an integer); it is kept as a bound.
    let cases = [
        (900, 4000, 256, 900, 0),
        (90, 400, 32, 90, 0),
        (45, 200, 45, 77, 0),
        (20, 30, 97, 131, 0),
        (64, 64, 64, 64, 0),
        (37, 53, 61, 29, 1),
    ];
    let imgs: Vec<Rgb> = cases
        .iter()
        .map(|&(h, w, ..)| Rgb {
            width: w,
            height: h,
            data: synthetic_image(w, h, 3, 1, 11),
        })
        .collect();
    let mut jobs = Vec::new();
    for (img, &(_, _, oh, ow, _)) in imgs.iter().zip(&cases) {
        for layout in ["channels_last", "contiguous"] {
            jobs.push((img, oh, ow, layout));
        }
    }
    let theirs_all = torch_resize(dir.path(), &jobs);
    for (k, (img, oh, ow, layout)) in jobs.iter().enumerate() {
        let (h, w, allowed) = (img.height, img.width, cases[k / 2].4);
        let ours = resize_u8(img, *oh, *ow);
        let theirs = &theirs_all[k];
        assert_eq!(theirs.len(), ours.len());
        let diff = ours.iter().zip(theirs).filter(|(a, b)| a != b).count();
        let worst = ours
            .iter()
            .zip(theirs)
            .map(|(a, b)| (*a as i32 - *b as i32).abs())
            .max()
            .unwrap_or(0);
        assert!(
            diff <= allowed && worst <= 1,
            "{h}×{w} → {oh}×{ow} ({layout}): {diff} bytes differ (max {worst})"
        );
    }
}

#[test]
fn fast_path_is_within_a_grey_level_of_exact() {
    let dir = tempfile::tempdir().unwrap();
    // 640×360 q20 cameras; 128×360 output: the fast path decodes at 1/2.
    let spec = ClipSpec {
        frames: 1,
        width: 640,
        height: 360,
        expert: false,
        seed: 5,
        ..Default::default()
    };
    let clip = write_clip(dir.path(), "clip", &spec).unwrap();
    let paths: Vec<_> = CAMERAS
        .iter()
        .map(|c| clip.join("camera").join(c).join("00000.jpg"))
        .collect();
    let refs: Vec<&Path> = paths.iter().map(|p| p.as_path()).collect();
    let mut cfg = ImageConfig {
        height: 128,
        width: 360,
        front_only: false,
        image_path: ImagePath::Exact,
    };
    let exact = build_image_u8(&refs, &cfg).unwrap();
    cfg.image_path = ImagePath::Fast;
    let fast = build_image_u8(&refs, &cfg).unwrap();
    let mad = mean_abs_diff(&exact, &fast);
    eprintln!("fast vs exact: mean abs diff {mad:.3} grey levels");
    assert!(
        mad <= 1.5,
        "fast path differs by {mad} grey levels on average"
    );
    assert!(
        mad > 0.0,
        "the paths should not coincide (different decode scale)"
    );
    // The decode scale the fast path picked really is reduced.
    let b = std::fs::read(&paths[1]).unwrap();
    let half = decode_jpeg(&b, &paths[1], 4).unwrap();
    assert_eq!((half.width, half.height), (320, 180));
    // Front-only: the whole front camera.
    cfg.front_only = true;
    let f = build_image_u8(&refs[1..2], &cfg).unwrap();
    assert_eq!(f.len(), 3 * 128 * 360);
    let _ = encode_jpeg(&[0; 12], 2, 2, 20).unwrap();
}
