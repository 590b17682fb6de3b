//! The main job: `bkd distill` with no arguments (`cargo xtask distill`).
//!
//! On a machine with no data it
//! 1. generates synthetic clips with bkd-sim (cached under `--root`/data),
//! 2. trains the 26.6M teacher briefly (reused on later runs when its
//!    config is unchanged),
//! 3. distils a 5.4M student with `bucketkd` and trains a 5.4M student with
//!    `none` beside it (same data, seed, budget),
//! 4. evaluates teacher and both students open loop on held-out clips
//!    (the last validation of each run) and closed loop on synthetic routes
//!    whose seeds differ from every training clip's,
//! 5. prints the comparison table and writes `comparison.json`,
//!    `comparison.md` and each run's curves.
//!
//! Everything runs at a reduced input (64×224, a 96×96 BEV at 0.5 m/px,
//! configs/main/*.toml, embedded in the binary) so that it finishes in
//! minutes on a CPU; the code path is the full-size one.

use anyhow::{Context, Result};
use bkd_core::objective::Variant;
use bkd_distill::config::RunConfig;
use bkd_distill::train::{RunOptions, Summary, train};
use bkd_experiment::{self as experiment, data::ClipSet, data::Recorded};
use bkd_sim::clip::clip_spec;
use bkd_sim::eval::{EvalConfig, RunRecord, evaluate, file_fnv1a64};
use bkd_sim::metrics::Criteria;

use bkd_eval::tcp_policy::{ControlOptions, TcpPolicy};
use bkd_tcp::TcpConfig;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// The embedded teacher config.
pub const TEACHER_TOML: &str = include_str!("../../../configs/main/teacher.toml");
/// The embedded student config.
pub const STUDENT_TOML: &str = include_str!("../../../configs/main/student.toml");

/// Settings of the main job.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// Folder of everything the main job writes (data, runs, comparison).
    #[arg(long, default_value = "runs/main")]
    root: PathBuf,
    /// Synthetic clips to record (clip k has scenario type k mod 9).
    #[arg(long, default_value_t = 9)]
    clips: usize,
    /// Frames per clip (27 are needed for one sample).
    #[arg(long, default_value_t = 140)]
    frames: usize,
    /// Camera width of the recorded clips.
    #[arg(long, default_value_t = 400)]
    cam_width: u32,
    /// Camera height of the recorded clips.
    #[arg(long, default_value_t = 225)]
    cam_height: u32,
    /// Seed of the recorded clips.
    #[arg(long, default_value_t = 0)]
    data_seed: u64,
    /// Seed of the closed-loop routes (must give other seeds than the clips').
    #[arg(long, default_value_t = 1_000_003)]
    route_seed: u64,
    /// Closed-loop routes per model (one per scenario type for 9).
    #[arg(long, default_value_t = 9)]
    routes: usize,
    /// Override a value of both embedded configs (e.g. `budget.epochs=2`).
    #[arg(long = "main-set", value_name = "KEY=VALUE")]
    main_set: Vec<String>,
}

/// A model's row of the comparison.
#[derive(Debug, serde::Serialize)]
struct Row {
    name: String,
    variant: Variant,
    parameters: i64,
    weights: PathBuf,
    steps: u64,
    first_loss: Option<f64>,
    last_loss: Option<f64>,
    val_loss: Option<f64>,
    ade: Option<f64>,
    fde: Option<f64>,
    action_accuracy: Option<f64>,
    closed_loop: serde_json::Value,
    driving_score: f64,
    route_completion: f64,
    success_rate: f64,
}

fn ensure_data(a: &Args, dir: &Path) -> Result<()> {
    let t = Instant::now();
    let set = ClipSet {
        clips: a.clips,
        frames: a.frames,
        width: a.cam_width,
        height: a.cam_height,
        seed: a.data_seed,
    };
    let progress = |done: usize, total: usize, info: &bkd_sim::clip::ClipInfo| {
        eprintln!(
            "  clip {done}/{total}: {} ({} frames)",
            info.name, info.frames
        )
    };
    match experiment::data::ensure_clips(&set, dir, &progress)? {
        Recorded::Cached => println!("[1/5] synthetic data: cached in {}", dir.display()),
        Recorded::Fresh(infos) => println!(
            "[1/5] synthetic data: {} clips recorded in {:.0} s -> {}",
            infos.len(),
            t.elapsed().as_secs_f64(),
            dir.display()
        ),
    }
    Ok(())
}

fn params(cfg: &TcpConfig) -> Result<i64> {
    let m = bkd_tcp::weights::TcpModel::new(cfg, tch::Device::Cpu)?;
    Ok(bkd_tcp::model::parameter_count(&m.vs))
}

fn fresh(dir: &Path) -> Result<()> {
    if dir.exists() {
        std::fs::remove_dir_all(dir).with_context(|| format!("clearing {}", dir.display()))?;
    }
    Ok(())
}

/// Runs the main job.
pub fn run(a: &Args, device: &str, threads: i32) -> Result<()> {
    if threads > 0 {
        tch::set_num_threads(threads);
    }
    let device = crate::device::parse_device(device)?;
    let started = Instant::now();
    let data = a.root.join("data");
    ensure_data(a, &data)?;
    let clips = data.join("clips");

    // Closed-loop routes must not reuse a training clip's seed.
    let train_seeds: Vec<u64> = (0..a.clips)
        .map(|k| clip_spec(k, a.data_seed).seed)
        .collect();
    let routes = experiment::data::routes(
        experiment::data::per_type_for(a.routes),
        a.route_seed,
        Some(a.routes),
    );
    experiment::data::check_routes_unseen(&routes, &train_seeds)?;

    let opts = |out: PathBuf, teacher: Option<PathBuf>| RunOptions {
        data: clips.clone(),
        out,
        teacher,
        device,
        progress: true,
        stop_after: None,
        inject_nan_at: Vec::new(),
    };

    // 2. The teacher, reused when its resolved config is unchanged.
    let t_cfg = RunConfig::from_toml_str(TEACHER_TOML, "configs/main/teacher.toml", &a.main_set)?;
    let t_dir = a.root.join("teacher");
    let t_weights = t_dir.join("model.safetensors");
    let t_summary_path = t_dir.join("summary.json");
    let same = std::fs::read_to_string(t_dir.join("config.toml")).ok() == Some(t_cfg.to_toml()?);
    let t_summary: serde_json::Value = if same && t_weights.exists() && t_summary_path.exists() {
        println!("[2/5] teacher: cached in {}", t_dir.display());
        serde_json::from_str(&std::fs::read_to_string(&t_summary_path)?)?
    } else {
        fresh(&t_dir)?;
        println!(
            "[2/5] teacher: training tcp-26.6m architecture at 64x224 -> {}",
            t_dir.display()
        );
        serde_json::to_value(train(&t_cfg, &opts(t_dir.clone(), None))?)?
    };

    // 3. The two students.
    let mut students: Vec<(Variant, Summary, RunConfig)> = Vec::new();
    for variant in [Variant::Bucketkd, Variant::None] {
        let mut set = vec![format!("variant={variant}")];
        set.extend(a.main_set.iter().cloned());
        let mut text: toml::Table = toml::from_str(STUDENT_TOML)?;
        if variant == Variant::None {
            text.remove("teacher");
        }
        let cfg =
            RunConfig::from_toml_str(&toml::to_string(&text)?, "configs/main/student.toml", &set)?;
        let dir = a.root.join(format!("student-{variant}"));
        fresh(&dir)?;
        println!("[3/5] student tcp-5.4m with {variant} -> {}", dir.display());
        let teacher = variant.spec().distill.then(|| t_weights.clone());
        let s = train(&cfg, &opts(dir, teacher))?;
        students.push((variant, s, cfg));
    }

    // 4. Closed loop on routes the training clips never saw.
    let mut rows = Vec::new();
    let get = |v: &serde_json::Value, k: &str| v["last_val"][k].as_f64();
    let mut entries: Vec<(String, Variant, TcpConfig, PathBuf, serde_json::Value)> = vec![(
        "teacher tcp-26.6m".into(),
        Variant::None,
        t_cfg.model.clone(),
        t_weights.clone(),
        t_summary,
    )];
    for (v, s, cfg) in &students {
        entries.push((
            format!("student tcp-5.4m {v}"),
            *v,
            cfg.model.clone(),
            s.model.clone(),
            serde_json::to_value(s)?,
        ));
    }
    // The privileged references on the same routes through the same
    // controller, never baselines: the ceiling (perfect waypoints) and the
    // blind floor (the same roll-out in a world without other actors, props
    // or signals: what following the route alone earns).
    let per_type = experiment::data::per_type_for(a.routes);
    let closed_loop = |policy: &mut dyn bkd_sim::eval::Policy,
                       name: &str,
                       dir: &str,
                       record: RunRecord|
     -> Result<bkd_sim::eval::EvalResults> {
        let t = Instant::now();
        let eval_dir = a.root.join("eval").join(dir);
        fresh(&eval_dir)?;
        let res = evaluate(
            &routes,
            policy,
            &EvalConfig {
                out: eval_dir,
                width: a.cam_width,
                height: a.cam_height,
                criteria: Criteria::default(),
                topdown: false,
                record,
                restart: true,
            },
            &mut |_, _, _, _| {},
        )?;
        println!(
            "[4/5] closed loop, {name}: {} routes in {:.0} s: {}",
            routes.len(),
            t.elapsed().as_secs_f64(),
            res.summary.one_line()
        );
        Ok(res)
    };
    let options = ControlOptions::default();
    let plain = |policy: &str| {
        let mut r = RunRecord::plain(
            policy,
            a.route_seed,
            per_type,
            routes.len(),
            a.cam_width,
            a.cam_height,
        );
        r.fusion = Some(options.mode.name().into());
        r.agent_limits = Some(options.post.name().into());
        r
    };
    let ceiling_res = closed_loop(
        &mut bkd_eval::oracle::OraclePolicy::new(options),
        "oracle ceiling (privileged reference)",
        "oracle",
        plain("oracle"),
    )?;
    let floor_res = closed_loop(
        &mut bkd_eval::blind::BlindPolicy::new(options),
        "blind floor (privileged reference)",
        "blind",
        plain("blind"),
    )?;
    let refs = bkd_eval::references::References {
        floor: floor_res,
        ceiling: ceiling_res,
    };
    let (ceiling, floor) = (&refs.ceiling.summary, &refs.floor.summary);
    let mut positions = Vec::new();
    for (name, variant, mcfg, weights, summary) in entries {
        let mut policy = TcpPolicy::from_config(&mcfg, &weights, options, device, &name)?;
        let mut record = plain("tcp");
        record.model = Some(name.clone());
        record.model_path = Some(policy.model_path().name());
        record.weights = Some(weights.display().to_string());
        record.weights_fnv1a64 = Some(file_fnv1a64(&weights)?);
        let dir = name.replace(' ', "-").replace('.', "_");
        let res = closed_loop(&mut policy, &name, &dir, record)?;
        positions.push(refs.position_of(&res.routes)?);
        rows.push(Row {
            name,
            variant,
            parameters: params(&mcfg)?,
            weights,
            steps: summary["steps"].as_u64().unwrap_or(0),
            first_loss: summary["first_loss"].as_f64(),
            last_loss: summary["last_loss"].as_f64(),
            val_loss: get(&summary, "val_loss"),
            ade: get(&summary, "ade"),
            fde: get(&summary, "fde"),
            action_accuracy: get(&summary, "action_accuracy"),
            driving_score: res.summary.driving_score,
            route_completion: res.summary.route_completion,
            success_rate: res.summary.success_rate,
            closed_loop: serde_json::to_value(&res.summary)?,
        });
    }

    // 5. The table.
    let f = |v: Option<f64>| v.map_or("-".to_string(), |x| format!("{x:.3}"));
    let mut md = String::from(
        "| model | params | steps | loss first → last | val_loss | ADE m | FDE m | action acc | DS | DS − floor (SE) | share of floor→ceiling | RC | success |\n|---|---|---|---|---|---|---|---|---|---|---|---|---|\n",
    );
    md.push_str(&format!(
        "| oracle ceiling (privileged reference: perfect waypoints, same controller) | - | - | - | - | - | - | - | {:.1} | {:+.1} | 1 | {:.1} | {:.2} |\n",
        ceiling.driving_score,
        ceiling.driving_score - floor.driving_score,
        ceiling.route_completion,
        ceiling.success_rate
    ));
    md.push_str(&format!(
        "| blind floor (privileged reference: the same roll-out without other actors or signals) | - | - | - | - | - | - | - | {:.1} | - | 0 | {:.1} | {:.2} |\n",
        floor.driving_score, floor.route_completion, floor.success_rate
    ));
    for (r, p) in rows.iter().zip(&positions) {
        md.push_str(&format!(
            "| {} | {:.1}M | {} | {} → {} | {} | {} | {} | {} | {:.1} | {:+.1} ({}) | {} | {:.1} | {:.2} |\n",
            r.name,
            r.parameters as f64 / 1e6,
            r.steps,
            f(r.first_loss),
            f(r.last_loss),
            f(r.val_loss),
            f(r.ade),
            f(r.fde),
            f(r.action_accuracy),
            r.driving_score,
            p.above_floor,
            p.above_floor_se.map_or("-".into(), |x| format!("{x:.1}")),
            p.share.map_or("-".into(), |x| format!("{x:.2}")),
            r.route_completion,
            r.success_rate
        ));
    }
    println!(
        "[5/5] comparison (open loop: held-out clips; closed loop: {} unseen routes)\n{md}",
        routes.len()
    );
    std::fs::write(a.root.join("comparison.md"), &md)?;
    std::fs::write(
        a.root.join("comparison.json"),
        serde_json::to_string_pretty(&serde_json::json!({
            "rows": rows,
            "ceiling": ceiling,
            "floor": floor,
            "positions": positions,
            "routes": routes.len(),
            "route_seed": a.route_seed,
            "data_seed": a.data_seed,
            "image": [64, 224],
            "seconds": started.elapsed().as_secs_f64(),
        }))?,
    )?;
    println!(
        "done in {:.0} s; curves: {}/*/curves/*.png, table: {}",
        started.elapsed().as_secs_f64(),
        a.root.display(),
        a.root.join("comparison.md").display()
    );
    Ok(())
}
