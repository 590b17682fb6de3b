//! The trainer's hooks (docs/training.md, "The trainer and its hooks"): a
//! hook of the caller's sees every step, validation and epoch end in order
//! and the end once; adding one does not change what the run computes
//! (final weights byte-equal to a run with the standard hooks only); an
//! error from a hook stops the run with that error.

use std::sync::{Arc, Mutex};

mod common;

use bkd_distill::config::RunConfig;
use bkd_distill::dist::Dist;
use bkd_distill::error::{Error, Result};
use bkd_distill::hooks::{Ctx, End, Hook};
use bkd_distill::log::{StepRecord, ValRecord};
use bkd_distill::train::train;
use bkd_distill::trainer::Trainer;
use common::{CONFIG, opts, record_clips};

/// Records what it is called with.
#[derive(Clone, Default)]
struct Recorder(Arc<Mutex<Vec<String>>>);

impl Hook for Recorder {
    fn on_step(&mut self, ctx: &Ctx, rec: &StepRecord) -> Result<()> {
        assert_eq!(
            ctx.state.global_step,
            rec.step + 1,
            "the state counts the step"
        );
        self.0.lock().unwrap().push(format!("step {}", rec.step));
        Ok(())
    }
    fn on_validation(&mut self, _ctx: &Ctx, rec: &ValRecord, improved: bool) -> Result<()> {
        assert!(rec.metrics.ade.is_finite());
        self.0
            .lock()
            .unwrap()
            .push(format!("val {} {}", rec.epoch, improved));
        Ok(())
    }
    fn on_epoch_end(&mut self, ctx: &Ctx, _best: bool) -> Result<()> {
        self.0
            .lock()
            .unwrap()
            .push(format!("epoch {}", ctx.state.epoch));
        Ok(())
    }
    fn on_finish(&mut self, _ctx: &Ctx, end: End) -> Result<()> {
        self.0.lock().unwrap().push(format!("end {end:?}"));
        Ok(())
    }
}

/// Fails at one step.
struct FailAt(u64);

impl Hook for FailAt {
    fn on_step(&mut self, _ctx: &Ctx, rec: &StepRecord) -> Result<()> {
        if rec.step == self.0 {
            return Err(Error::config("hook", format!("stop at step {}", rec.step)));
        }
        Ok(())
    }
}

#[test]
fn hooks_see_every_event_and_change_nothing() {
    tch::set_num_threads(1);
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    record_clips(&data, 8);
    let cfg = RunConfig::from_toml_str(CONFIG, "hooks test", &[]).unwrap();

    // the standard hooks only
    let plain = dir.path().join("plain");
    let summary = train(&cfg, &opts(&data, plain.clone(), None)).unwrap();
    assert!(summary.finished && summary.steps >= 4, "{summary:?}");

    // the standard hooks and a recorder
    let with = dir.path().join("with");
    let single = Dist::single();
    let trainer = Trainer::start(&cfg, &opts(&data, with.clone(), None), &single).unwrap();
    let rec = Recorder::default();
    let mut hooks = trainer.standard_hooks().unwrap();
    hooks.push(Box::new(rec.clone()));
    let s2 = trainer.fit(&mut hooks).unwrap();
    assert_eq!(s2.steps, summary.steps);
    let events = rec.0.lock().unwrap().clone();
    let per_epoch = summary.steps / 2;
    let mut want = Vec::new();
    for e in 0..2u64 {
        for k in 0..per_epoch {
            want.push(format!("step {}", e * per_epoch + k));
        }
        // the first validation is the best so far; the second when the
        // run's best is at its last step
        let improved = e == 0 || summary.best_step == Some(summary.steps);
        want.push(format!("val {e} {improved}"));
        want.push(format!("epoch {}", e + 1));
    }
    want.push("end Finished".into());
    assert_eq!(events, want);
    assert_eq!(
        std::fs::read(plain.join("model.safetensors")).unwrap(),
        std::fs::read(with.join("model.safetensors")).unwrap(),
        "a hook that only observes changed the weights"
    );
    assert_eq!(
        std::fs::read_to_string(plain.join("log.jsonl"))
            .unwrap()
            .lines()
            .count(),
        std::fs::read_to_string(with.join("log.jsonl"))
            .unwrap()
            .lines()
            .count()
    );

    // a hook's error stops the run with that error
    let fail = dir.path().join("fail");
    let trainer = Trainer::start(&cfg, &opts(&data, fail.clone(), None), &single).unwrap();
    let mut hooks: Vec<Box<dyn Hook>> = vec![Box::new(FailAt(1))];
    let err = trainer.fit(&mut hooks).unwrap_err();
    assert!(err.to_string().contains("stop at step 1"), "{err}");
    assert!(!fail.join("model.safetensors").exists());
}
