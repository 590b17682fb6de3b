//! Routes driven at once (`ClosedLoopSpec::workers`, `bkd eval
//! --route-workers`, `[closed_loop] workers`): a pool of TCP policies, one
//! thread each, scores every route exactly as one policy does at the same
//! intra-op thread count, records that count, and refuses to resume a
//! folder driven at another one. Its own test binary, since it changes the
//! process-wide libtorch thread count.

use bkd_core::checkpoint::StorageDtype;
use bkd_eval::tcp_policy::ControlOptions;
use bkd_eval::{ClosedLoopSpec, EvalRequest, camera_for_input, evaluate};
use bkd_sim::metrics::Criteria;
use bkd_tcp::TcpConfig;
use bkd_tcp::weights::TcpModel;
use std::path::{Path, PathBuf};
use tch::Device;

fn tiny() -> TcpConfig {
    TcpConfig {
        resnet_blocks: [1, 1, 1, 1],
        resnet_width: 8,
        fc_dim: 64,
        measurement_dim: 16,
        join_dim: 32,
        hidden_dim: 32,
        dropout: 0.0,
        ..TcpConfig::student_5m().with_input(32, 96)
    }
}

fn request(model: &TcpConfig, weights: &Path, out: PathBuf, workers: usize) -> EvalRequest {
    let (width, height) = camera_for_input(32, 96, false);
    EvalRequest {
        name: "pool".into(),
        model: model.clone(),
        weights: weights.to_path_buf(),
        open_loop: None,
        closed_loop: Some(ClosedLoopSpec {
            route_seed: 1_000_003,
            per_type: 1,
            routes: Some(4),
            width,
            height,
            control: ControlOptions::default(),
            topdown: false,
            // 2 s of driving per route: a test of the plumbing and of
            // determinism, not of driving
            criteria: Criteria {
                timeout_base: 2.0,
                timeout_per_m: 0.0,
                blocked_s: 2.0,
                ..Criteria::default()
            },
            workers,
            references: None,
            visuals: bkd_sim::visuals::VisualsMode::Plain,
        }),
        latency: None,
        device: Device::Cpu,
        out,
        restart: false,
    }
}

fn routes_of(out: &Path) -> Vec<(String, Vec<u8>)> {
    let dir = out.join("closed_loop").join("routes");
    let mut v: Vec<_> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| {
            let p = e.unwrap().path();
            let name = p.file_name().unwrap().to_string_lossy().into_owned();
            (name, std::fs::read(&p).unwrap())
        })
        .collect();
    v.sort();
    v
}

fn model_threads(out: &Path) -> serde_json::Value {
    let run: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("closed_loop").join("run.json")).unwrap())
            .unwrap();
    run["model_threads"].clone()
}

#[test]
fn routes_driven_at_once_score_as_one_at_a_time() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = tiny();
    tch::manual_seed(11);
    let weights = dir.path().join("w.safetensors");
    TcpModel::new(&cfg, Device::Cpu)
        .unwrap()
        .save(&weights, StorageDtype::F32)
        .unwrap();

    // two routes at once on two threads: one model thread each
    tch::set_num_threads(2);
    let pool = dir.path().join("pool");
    let a = evaluate(&request(&cfg, &weights, pool.clone(), 2), &mut |_| {}).unwrap();
    assert_eq!(tch::get_num_threads(), 2, "the thread count is restored");
    assert_eq!(model_threads(&pool), 1);

    // one route at a time on one thread
    tch::set_num_threads(1);
    let one = dir.path().join("one");
    let b = evaluate(&request(&cfg, &weights, one.clone(), 1), &mut |_| {}).unwrap();
    assert_eq!(model_threads(&one), 1);

    let (ra, rb) = (routes_of(&pool), routes_of(&one));
    assert_eq!(ra.len(), 4);
    assert_eq!(ra, rb, "route files differ between the pool and one policy");
    let (ca, cb) = (a.closed_loop.unwrap(), b.closed_loop.unwrap());
    assert_eq!(ca.routes, cb.routes);
    assert_eq!(ca.summary, cb.summary);
    let frames: Vec<u64> = ra
        .iter()
        .map(|(_, b)| {
            serde_json::from_slice::<serde_json::Value>(b).unwrap()["frames"]
                .as_u64()
                .unwrap()
        })
        .collect();
    assert!(frames.iter().all(|&f| f > 0), "{frames:?}");

    // an interrupted pool run resumes: one route file removed is driven
    // again, to the same bytes
    std::fs::remove_file(pool.join("closed_loop/routes/route_002.json")).unwrap();
    tch::set_num_threads(2);
    evaluate(&request(&cfg, &weights, pool.clone(), 2), &mut |_| {}).unwrap();
    assert_eq!(routes_of(&pool), rb);

    // the same folder at another model thread count is refused, by name
    let err = evaluate(&request(&cfg, &weights, pool.clone(), 1), &mut |_| {})
        .unwrap_err()
        .to_string();
    assert!(err.contains("model_threads"), "{err}");

    // no worker is a configuration error that names the field
    let err = evaluate(
        &request(&cfg, &weights, dir.path().join("none"), 0),
        &mut |_| {},
    )
    .unwrap_err()
    .to_string();
    assert!(err.contains("closed_loop.workers"), "{err}");
}
