//! The `results.md` section between the blind floor and the oracle
//! ceiling ([`crate::references`] drives them): each row's DS − floor,
//! paired per route, and its share of floor→ceiling.

use super::{Row, label};
use crate::references::Floors;

/// The `results.md` section: floor and ceiling, and each row's DS − floor
/// (paired per route, with its SE) and share of floor→ceiling.
pub fn markdown(rows: &[Row], f: &Floors) -> String {
    let mut s = format!(
        "\n## Between the blind floor and the oracle ceiling\n\nPrivileged references on the same {} routes as the models, through the same controller (`{}/`): the **blind floor** drives the expert's roll-out in a world without any other actor, prop or signal (what following the route alone earns), the **oracle ceiling** the expert's roll-out in the real world. DS − floor is paired per route (SE = std of the per-route differences / √routes); share = (DS − floor) / (ceiling − floor).\n\n| model | DS | DS − floor | SE | share of floor→ceiling |\n|---|---|---|---|---|\n| blind floor (privileged reference) | {:.1} | - | - | 0 |\n| oracle ceiling (privileged reference) | {:.1} | {:+.1} | - | 1 |\n",
        f.floor.len(),
        f.dir.display(),
        f.floor_ds,
        f.ceiling_ds,
        f.ceiling_ds - f.floor_ds,
    );
    for r in rows {
        match bkd_eval::references::position(&r.route_ds, &f.floor, &f.ceiling) {
            Ok(p) => s.push_str(&format!(
                "| {} | {:.1} | {:+.1} | {} | {} |\n",
                label(r),
                p.ds,
                p.above_floor,
                p.above_floor_se.map_or("-".into(), |x| format!("{x:.1}")),
                p.share.map_or("-".into(), |x| format!("{x:.2}")),
            )),
            Err(_) => s.push_str(&format!("| {} | - | - | - | - |\n", label(r))),
        }
    }
    s
}
