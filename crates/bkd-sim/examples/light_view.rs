//! At which camera sizes can a 64×224 camera planner see its own light?
//!
//! Runs [`bkd_sim::light_view::check_stop_poses`] (the test
//! `the_ego_sees_its_light_change_from_every_stop_pose`, at more poses) for
//! each camera size given as WxH: the ego's centre from the front bumper on
//! the stop line to 20 m before it in 0.5 m steps, on both lanes of every
//! signalised approach of the cross junction (36 × 8 = 288 poses). Prints,
//! per size, the poses that fail and how many of those (on either lane)
//! fall 6.8–8.2 m before the line, the left lane's seam band (docs/sim.md,
//! "Lights") where 400×225 is blind too. `docs/evaluation.md` ("Camera resolution") quotes its output.
//!
//! ```sh
//! cargo run --release -p bkd-sim --example light_view -- 400x225 352x198 256x144 128x72
//! ```

use bkd_sim::light_view::{bumper_on_line, check_stop_poses};

fn main() -> Result<(), String> {
    let sizes: Vec<(u32, u32)> = std::env::args()
        .skip(1)
        .map(|a| {
            let (w, h) = a
                .split_once('x')
                .ok_or_else(|| format!("'{a}': a camera size is WxH, e.g. 400x225"))?;
            let n = |t: &str| {
                t.parse::<u32>()
                    .ok()
                    .filter(|v| *v > 0)
                    .ok_or_else(|| format!("'{a}': '{t}' is not a positive number of pixels"))
            };
            Ok((n(w)?, n(h)?))
        })
        .collect::<Result<_, String>>()?;
    if sizes.is_empty() {
        return Err("give camera sizes as WxH, e.g. 400x225 128x72".into());
    }
    let backs: Vec<f64> = (0..36).map(|k| bumper_on_line() + 0.5 * k as f64).collect();
    println!(
        "| camera | poses | fail | of them 6.8-8.2 m before the line | failing distances (m) |"
    );
    println!("|---|---|---|---|---|");
    for (w, h) in sizes {
        let poses = check_stop_poses(w, h, &backs).map_err(|e| e.to_string())?;
        let failed: Vec<_> = poses.iter().filter(|p| p.failure.is_some()).collect();
        let band = failed
            .iter()
            .filter(|p| (6.8..=8.2).contains(&p.back_m))
            .count();
        let mut at: Vec<f64> = failed.iter().map(|p| p.back_m).collect();
        at.sort_by(f64::total_cmp);
        at.dedup();
        let at: Vec<String> = at.iter().map(|b| format!("{b:.2}")).collect();
        println!(
            "| {w}×{h} | {} | {} | {band} | {} |",
            poses.len(),
            failed.len(),
            at.join(", ")
        );
    }
    Ok(())
}
