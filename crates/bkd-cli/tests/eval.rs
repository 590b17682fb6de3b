//! `bkd eval` and `bkd eval compare` on a tiny synthetic data root with a
//! random-init tcp-5.4m at 64×96: the held-out split, a short closed loop,
//! latency, the comparison table and chart, and bad input refused clearly.
//! (The library's own test, `bkd_eval`, checks the numbers.)

use bkd_core::checkpoint::StorageDtype;
use bkd_tcp::Preset;
use bkd_tcp::weights::TcpModel;
use tch::Device;

mod common;
use common::{bkd, p, text};

#[test]
fn eval_writes_reports_and_compare_tabulates_them() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("data");
    bkd_sim::clip::generate(
        &bkd_sim::clip::GenConfig {
            out: root.clone(),
            clips: 3,
            seed: 2,
            width: 160,
            height: 90,
            max_frames: Some(30),
        },
        &|_, _, _| {},
    )
    .unwrap();
    let w = dir.path().join("w.safetensors");
    tch::manual_seed(1);
    TcpModel::new(&Preset::Tcp5m.config().with_input(64, 96), Device::Cpu)
        .unwrap()
        .save(&w, StorageDtype::F32)
        .unwrap();
    let e1 = dir.path().join("e1");
    let model = [
        "eval",
        "--model",
        "tcp-5.4m",
        "--input",
        "64x96",
        "--weights",
        p(&w),
    ];
    let common = [&model[..], &["--data", p(&root), "--workers", "1"]].concat();
    // one route, cut at 1 s
    let one_route = [
        "--closed-loop",
        "--per-type",
        "1",
        "--routes",
        "1",
        "--route-timeout",
        "1",
    ];
    let mut args = common.to_vec();
    args.extend(["--split", "val", "--holdout", "0.5"]);
    args.extend(one_route);
    args.extend([
        "--latency-iters",
        "1",
        "--latency-warmup",
        "0",
        "--out",
        p(&e1),
    ]);
    let o = bkd(&args);
    assert!(o.status.success(), "{}", text(&o));
    let r: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(e1.join("eval.json")).unwrap()).unwrap();
    // holdout 0.5 of 3 clips: the last 2 by name, as training splits
    assert_eq!(r["open_loop"]["clips"].as_array().unwrap().len(), 2);
    assert_eq!(r["model"]["name"], "tcp-5.4m");
    // the camera the open-loop clips were recorded with, not the 128×72
    // that covers 64×96
    assert_eq!(r["closed_loop"]["camera"], serde_json::json!([160, 90]));
    assert!(
        text(&o).contains("camera 160x90, the clips'"),
        "{}",
        text(&o)
    );
    assert_eq!(r["closed_loop"]["routes"].as_array().unwrap().len(), 1);
    // the blind floor and the oracle ceiling on the same route, same cut
    let refs = &r["closed_loop"]["references"];
    assert_eq!(refs["floor_routes"].as_array().unwrap().len(), 1);
    assert_eq!(refs["ceiling_routes"].as_array().unwrap().len(), 1);
    assert_eq!(refs["position"]["routes"], 1);
    assert_eq!(
        refs["position"]["ds"],
        r["closed_loop"]["routes"][0]["driving_score"]
    );
    assert!(e1.join("references/blind/results.json").is_file());
    assert!(e1.join("references/oracle/results.json").is_file());
    let md = std::fs::read_to_string(e1.join("eval.md")).unwrap();
    assert!(md.contains("| blind floor |"), "{md}");
    assert!(md.contains("share of floor→ceiling"), "{md}");
    // the closed loop's summary as TensorBoard events
    let tb: Vec<_> = std::fs::read_dir(e1.join("tb"))
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert!(
        tb.len() == 1 && tb[0].starts_with("events.out.tfevents."),
        "{tb:?}"
    );
    assert_eq!(r["latency"]["fp32"]["iters"], 1);
    assert!(e1.join("eval.md").is_file());
    assert!(e1.join("closed_loop/topdown/route_000.png").is_file());

    // every clip, open loop only
    let e2 = dir.path().join("e2");
    let mut args = common.to_vec();
    args.extend([
        "--split",
        "all",
        "--no-latency",
        "--name",
        "again",
        "--out",
        p(&e2),
    ]);
    let o = bkd(&args);
    assert!(o.status.success(), "{}", text(&o));
    let r2: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(e2.join("eval.json")).unwrap()).unwrap();
    assert_eq!(r2["open_loop"]["clips"].as_array().unwrap().len(), 3);
    assert!(r2["closed_loop"].is_null() && r2["latency"].is_null());

    // closed loop only: no clip to take the camera from, so the smallest
    // 16:9 camera whose crop and join covers 64×96
    let e3 = dir.path().join("e3");
    let mut args = model.to_vec();
    args.extend(["--no-open-loop", "--no-latency", "--no-topdown"]);
    args.extend(one_route);
    args.extend(["--no-references", "--out", p(&e3)]);
    let o = bkd(&args);
    assert!(o.status.success(), "{}", text(&o));
    let r3: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(e3.join("eval.json")).unwrap()).unwrap();
    assert_eq!(r3["closed_loop"]["camera"], serde_json::json!([128, 72]));
    assert!(r3["closed_loop"]["references"].is_null());
    assert!(!e3.join("references").exists());

    let png = dir.path().join("cmp/chart.png");
    let o = bkd(&["eval", "compare", p(&e1), p(&e2), "--out", p(&png)]);
    assert!(o.status.success(), "{}", text(&o));
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(
        out.contains("| tcp-5.4m |") && out.contains("| again |"),
        "{out}"
    );
    assert!(png.is_file() && png.with_extension("md").is_file());
    // an evaluation without references of its own (as an experiment's
    // cells are) placed between references driven elsewhere on its route
    // the share of floor→ceiling column of the first row that `is_row` picks
    let share = |out: &str, is_row: &dyn Fn(&str) -> bool| -> String {
        let row = out
            .lines()
            .find(|l| is_row(l))
            .unwrap_or_else(|| panic!("no such row in {out}"));
        row.split('|').nth(11).unwrap().trim().to_string()
    };
    let plain_row = |l: &str| l.starts_with("| tcp-5.4m |");
    let png3 = dir.path().join("cmp/with-refs.png");
    let o = bkd(&["eval", "compare", p(&e3), "--out", p(&png3)]);
    assert!(o.status.success(), "{}", text(&o));
    assert_eq!(share(&String::from_utf8_lossy(&o.stdout), &plain_row), "-");
    assert!(!text(&o).contains("placed between"), "{}", text(&o));
    let refs_dir = e1.join("references");
    let o = bkd(&[
        "eval",
        "compare",
        p(&e1),
        p(&e3),
        "--references",
        p(&refs_dir),
        "--out",
        p(&png3),
    ]);
    assert!(o.status.success(), "{}", text(&o));
    let out = String::from_utf8_lossy(&o.stdout).into_owned();
    let own = share(&out, &plain_row);
    let lent = share(&out, &|l| l.starts_with("| tcp-5.4m [") && l.contains("e3"));
    // the same references (one route), so a share exactly where e1 has one
    assert_eq!(own == "-", lent == "-", "{out}");
    // e3 (and only e3, e1 has references of its own) was placed between
    // e1's floor and ceiling, whatever the share
    let floor = r["closed_loop"]["references"]["position"]["floor"]
        .as_f64()
        .unwrap();
    let all = text(&o);
    let said: Vec<&str> = all
        .lines()
        .filter(|l| l.contains("placed between the references"))
        .collect();
    assert_eq!(said.len(), 1, "{all}");
    assert!(
        said[0].contains("e3") && said[0].contains(&format!("floor {floor:.1}")),
        "{}",
        said[0]
    );
    // a folder without the references' files is named in the error
    let o = bkd(&[
        "eval",
        "compare",
        p(&e3),
        "--references",
        p(&e2),
        "--out",
        p(&png3),
    ]);
    assert!(
        !o.status.success() && text(&o).contains("blind/results.json"),
        "{}",
        text(&o)
    );

    // bad input
    let mut args = common.to_vec();
    args.extend(["--split", "bogus", "--out", p(&e2)]);
    let o = bkd(&args);
    assert!(
        !o.status.success() && text(&o).contains("'bogus'"),
        "{}",
        text(&o)
    );
    let o = bkd(&[
        "eval",
        "--model",
        "tcp-10.3m",
        "--input",
        "64x96",
        "--weights",
        p(&w),
        "--no-open-loop",
        "--no-latency",
        "--out",
        p(&e2),
    ]);
    assert!(
        !o.status.success() && text(&o).contains("w.safetensors"),
        "{}",
        text(&o)
    );
    let o = bkd(&[
        "eval",
        "--model",
        "tcp-5.4m",
        "--weights",
        p(&w),
        "--out",
        p(&e2),
    ]);
    assert!(
        !o.status.success() && text(&o).contains("--data"),
        "{}",
        text(&o)
    );
    let o = bkd(&["eval", "compare", p(&root)]);
    assert!(
        !o.status.success() && text(&o).contains("eval.json"),
        "{}",
        text(&o)
    );
}
