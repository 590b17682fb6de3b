//! `visuals = "plain"` keeps the world of commit c19fdf7 byte for byte.
//!
//! The two golden hashes below were computed by this very file on commit
//! c19fdf7 (before visual variety existed), with the calls it makes there:
//! `write_clip` on one clip of every scenario type, and the closed loop's
//! `run_route` with the expert behind a policy that asks for the camera
//! images. The plain world must give the same bytes: a change that moves a
//! pixel, a box or a digit of a plain clip, or a camera frame of the plain
//! closed loop, fails here. To recompute on purpose, run
//! `cargo test --workspace --test plain_bytes -- --nocapture` and read the
//! printed hashes (then say in the commit why plain moved).

use bkd_sim::SimError;
use bkd_sim::agents::Control;
use bkd_sim::clip::{clip_spec, write_clip};
use bkd_sim::eval::{
    EvalConfig, ExpertPolicy, Policy, RouteInfo, RunRecord, SensorFrame, run_route,
};
use bkd_sim::metrics::Criteria;
use bkd_sim::scenario::{ScenarioKind, route_set};
use bkd_sim::world::World;
use std::path::Path;

/// FNV-1a 64 over `bytes`, continuing from `h`.
fn fnv(mut h: u64, bytes: &[u8]) -> u64 {
    for &b in bytes {
        h ^= b as u64;
        h = h.wrapping_mul(0x0000_0100_0000_01B3);
    }
    h
}

const FNV0: u64 = 0xcbf2_9ce4_8422_2325;

/// Hash of every file under `root`: relative paths (sorted) and contents.
fn hash_tree(root: &Path) -> u64 {
    fn walk(dir: &Path, out: &mut Vec<std::path::PathBuf>) {
        for e in std::fs::read_dir(dir).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                walk(&p, out);
            } else {
                out.push(p);
            }
        }
    }
    let mut files = vec![];
    walk(root, &mut files);
    files.sort();
    let mut h = FNV0;
    for f in files {
        let rel = f.strip_prefix(root).unwrap().to_string_lossy().into_owned();
        h = fnv(h, rel.as_bytes());
        h = fnv(h, &std::fs::read(&f).unwrap());
    }
    h
}

/// One plain clip per scenario type (seed 7, 64×36, 30 frames).
pub const PLAIN_CLIPS_FNV: u64 = 0x2625_311e_142e_3401;
/// Closed-loop camera frames (every 10th, 64×36) and route results of the
/// expert on the first 16 routes of `route_set(1, 3)`.
pub const PLAIN_LOOP_FNV: u64 = 0x592a_a308_1db0_f0b4;

#[test]
fn plain_clips_are_the_bytes_of_c19fdf7() {
    let root = tempfile::tempdir().unwrap();
    for k in 0..ScenarioKind::ALL.len() {
        write_clip(&clip_spec(k, 7), root.path(), 64, 36, Some(30)).unwrap();
    }
    let h = hash_tree(root.path());
    println!("plain clips: {h:#018x}");
    assert_eq!(h, PLAIN_CLIPS_FNV, "plain clips drifted from c19fdf7");
}

/// The expert, asking for images and hashing every 10th frame it gets.
struct Hashing {
    expert: ExpertPolicy,
    h: u64,
}

impl Policy for Hashing {
    fn name(&self) -> String {
        "hashing-expert".into()
    }
    fn reset(&mut self, info: &RouteInfo) -> Result<(), SimError> {
        self.expert.reset(info)
    }
    fn act(&mut self, frame: &SensorFrame, world: &World) -> Result<Control, SimError> {
        if frame.frame.is_multiple_of(10) {
            for img in &frame.images {
                self.h = fnv(self.h, img.as_raw());
            }
        }
        self.expert.act(frame, world)
    }
}

#[test]
fn plain_closed_loop_is_the_bytes_of_c19fdf7() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = EvalConfig {
        out: dir.path().to_path_buf(),
        width: 64,
        height: 36,
        criteria: Criteria::default(),
        topdown: false,
        record: RunRecord::plain("hashing-expert", 3, 1, 16, 64, 36),
        restart: false,
    };
    let mut policy = Hashing {
        expert: ExpertPolicy::default(),
        h: FNV0,
    };
    for spec in route_set(1, 3) {
        let (res, _) = run_route(&spec, &mut policy, &cfg);
        policy.h = fnv(policy.h, &serde_json::to_vec(&res).unwrap());
    }
    println!("plain closed loop: {:#018x}", policy.h);
    assert_eq!(
        policy.h, PLAIN_LOOP_FNV,
        "plain closed loop drifted from c19fdf7"
    );
}
