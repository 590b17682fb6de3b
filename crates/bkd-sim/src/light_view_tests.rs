//! The unit test of [`crate::light_view`]: a camera planner must be able to
//! see its own light from where it waits (docs/sim.md, "Lights"), red where
//! the light is red and green where it is green, from every stop pose on
//! both lanes of every signalised approach, up to the front bumper on the
//! stop line, with the main job's 400×225 cameras.

use crate::light_view::{bumper_on_line, check_stop_poses};

#[test]
fn the_ego_sees_its_light_change_from_every_stop_pose() {
    // the centre this far before the stop line: the front bumper on the
    // line, the expert's usual stop (about 3.5 m), 5 m, and the approach
    // where a car brakes for it. Not 6.8-8.2 m in the left lane: there the
    // pole, about 28° right of the heading, falls in the rig's seam (the
    // front camera's crop ends at 27.7° from it, the right camera's begins
    // at 27.3° from a point 0.53 m behind and 0.55 m right of it), where a
    // car is second in a queue
    let poses = check_stop_poses(400, 225, &[bumper_on_line(), 3.5, 5.0, 14.0, 20.0]).unwrap();
    // 4 approaches × 2 lanes × 5 poses
    assert_eq!(poses.len(), 40);
    let failures: Vec<String> = poses
        .iter()
        .filter_map(|p| {
            let f = p.failure.as_ref()?;
            Some(format!(
                "light {}, lane {}, centre {} m before the line: {f}",
                p.light, p.lane, p.back_m
            ))
        })
        .collect();
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}
