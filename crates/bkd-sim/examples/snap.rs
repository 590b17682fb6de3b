//! Saves the three front cameras of a scenario at a given step as one PNG
//! (a development aid).

use bkd_sim::expert::Expert;
use bkd_sim::scenario::{Scenario, ScenarioKind};
use bkd_sim::sensors::{Cameras, jpeg_roundtrip};

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let kind = ScenarioKind::from_name(
        args.get(1)
            .map_or("SignalizedJunctionLeftTurn", |s| s.as_str()),
    )
    .expect("kind");
    let steps: usize = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(80);
    let sc = Scenario::build(kind, 3).expect("scenario");
    let mut w = sc.world.clone();
    let mut e = Expert::default();
    for _ in 0..steps {
        let o = e.act(&w, &sc.route);
        w.step(&o.control);
    }
    let mut cams = Cameras::new(400, 225);
    let imgs = cams.render(&w);
    let mut m = image::RgbImage::new(1200, 225);
    for (i, img) in imgs.iter().enumerate() {
        let img = jpeg_roundtrip(img).expect("jpeg");
        image::imageops::replace(&mut m, &img, i as i64 * 400, 0);
    }
    m.save("/tmp/snap.png").expect("save");
}
