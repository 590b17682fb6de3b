//! The teacher's outputs for a training batch (docs/training.md, "Teacher
//! cache"): rows the cache holds are read, the teacher runs only on the
//! others, and the outputs are assembled in the batch's row order.

use bkd_data::{Batch, SampleId};
use bkd_tcp::TcpInput;
use tch::Tensor;

use crate::cache::TeacherCache;
use crate::error::Result;
use crate::step::{Distiller, TeacherOutputs};

/// The teacher's outputs for a batch from the cache, or computed live
/// and stored; `None` without a cache (the step runs the teacher itself).
pub(crate) fn teacher_for_batch(
    d: &Distiller,
    cache: Option<&TeacherCache>,
    b: &Batch,
) -> Result<Option<TeacherOutputs>> {
    let Some(cache) = cache else {
        return Ok(None);
    };
    teacher_from_cache(d, cache, &b.ids, &b.tcp_input())
}

/// Selects rows `idx` (dimension 0) of every tensor of a TCP input.
fn select_rows(x: &TcpInput, idx: &Tensor) -> Result<TcpInput> {
    Ok(TcpInput {
        image: x.image.f_index_select(0, idx)?,
        state: x.state.f_index_select(0, idx)?,
        target_point: x.target_point.f_index_select(0, idx)?,
    })
}

/// The teacher's outputs for the batch `ids` / `x` with the cache: rows the
/// cache holds are read, the teacher runs only on the others (rows of `x`
/// selected with `index_select`), those are stored, and the outputs are
/// assembled in the batch's row order. With no row held it is one forward
/// on the whole batch, as without a cache.
///
/// The teacher runs in evaluation mode (BatchNorm running statistics, no
/// dropout), so a row's outputs do not depend on the other rows of its
/// batch: the assembled outputs can differ from a whole-batch forward only
/// by the floating-point reduction order of kernels whose blocking depends
/// on the batch size (as cached outputs, computed in another batch, always
/// could).
///
/// Cached rows whose names do not match the variant's, or whose shapes or
/// dtypes do not match the fresh rows', are withdrawn
/// ([`TeacherCache::reject`]: counted corrupt, deleted) and the whole batch
/// is computed live. `None` when `d` has no teacher.
fn teacher_from_cache(
    d: &Distiller,
    cache: &TeacherCache,
    ids: &[SampleId],
    x: &TcpInput,
) -> Result<Option<TeacherOutputs>> {
    let rows = cache.get_rows(ids, x.image.device())?;
    let names = TeacherOutputs::names(d.variant().spec().m1);
    let names_ok = rows.hit.is_empty()
        || rows
            .tensors
            .iter()
            .map(|(n, _)| n.as_str())
            .eq(names.iter().copied());
    if names_ok && !rows.hit.is_empty() {
        if rows.missing.is_empty() {
            return Ok(Some(TeacherOutputs::from_named(rows.tensors)));
        }
        let as_index = |v: &[usize]| {
            Tensor::from_slice(&v.iter().map(|&i| i as i64).collect::<Vec<_>>())
                .to_device(x.image.device())
        };
        let (hit_idx, miss_idx) = (as_index(&rows.hit), as_index(&rows.missing));
        let Some(fresh) = d.teacher_outputs(&select_rows(x, &miss_idx)?)? else {
            return Ok(None);
        };
        let fresh_named = fresh.named();
        let consistent = fresh_named.len() == rows.tensors.len()
            && fresh_named
                .iter()
                .zip(&rows.tensors)
                .all(|((_, f), (_, c))| f.kind() == c.kind() && f.size()[1..] == c.size()[1..]);
        if consistent {
            let miss_ids: Vec<SampleId> = rows.missing.iter().map(|&i| ids[i].clone()).collect();
            cache.put_batch(&miss_ids, &fresh_named)?;
            let mut out = Vec::with_capacity(fresh_named.len());
            for ((name, f), (_, c)) in fresh_named.iter().zip(&rows.tensors) {
                let mut size = f.size();
                size[0] = ids.len() as i64;
                let t = Tensor::f_empty(&size, (f.kind(), f.device()))?
                    .f_index_copy(0, &miss_idx, f)?
                    .f_index_copy(0, &hit_idx, &c.f_to_device(f.device())?)?;
                out.push((name.to_string(), t));
            }
            return Ok(Some(TeacherOutputs::from_named(out)));
        }
    }
    if !rows.hit.is_empty() {
        // Held rows that do not fit this teacher's outputs: withdraw them.
        let hit_ids: Vec<SampleId> = rows.hit.iter().map(|&i| ids[i].clone()).collect();
        cache.reject(&hit_ids);
    }
    let live = d.teacher_outputs(x)?;
    if let Some(t) = &live {
        cache.put_batch(ids, &t.named())?;
    }
    Ok(live)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cache::CacheKey;
    use crate::objective::Variant;
    use crate::step::KdConfig;
    use bkd_tcp::weights::TcpModel;
    use bkd_tcp::{FrozenTcp, TcpConfig};
    use tch::Device;
    use tch::Kind;

    /// A PlanKD distiller (M1: the cache holds `pred_wp` and `ib_input`)
    /// with a tcp-5.4m student and a randomly initialised tcp-5.4m teacher
    /// at 64×96, and a 4-row input.
    fn tiny() -> (Distiller, Vec<SampleId>, TcpInput) {
        tch::manual_seed(42);
        let cfg = TcpConfig::student_5m().with_input(64, 96);
        let teacher = FrozenTcp::new(TcpModel::new(&cfg, Device::Cpu).unwrap());
        let student = TcpModel::new(&cfg, Device::Cpu).unwrap();
        let d = Distiller::new(
            Variant::Plankd,
            &KdConfig::default(),
            student,
            Some(teacher),
            None,
        )
        .unwrap();
        let ids = (0..4)
            .map(|f| SampleId {
                clip: "clip".into(),
                frame: f,
            })
            .collect();
        let opts = (Kind::Float, Device::Cpu);
        let x = TcpInput {
            image: Tensor::randn([4, 3, 64, 96], opts),
            state: Tensor::randn([4, 9], opts),
            target_point: Tensor::randn([4, 2], opts),
        };
        (d, ids, x)
    }

    fn key() -> CacheKey {
        CacheKey::new(1, &"partial").unwrap()
    }

    /// Stores rows `rows` of the full-batch outputs `full`.
    fn store_rows(c: &TeacherCache, ids: &[SampleId], full: &TeacherOutputs, rows: &[i64]) {
        let idx = Tensor::from_slice(rows);
        let sel: Vec<(&str, Tensor)> = full
            .named()
            .into_iter()
            .map(|(n, t)| (n, t.index_select(0, &idx)))
            .collect();
        let named: Vec<(&str, &Tensor)> = sel.iter().map(|(n, t)| (*n, t)).collect();
        let row_ids: Vec<SampleId> = rows.iter().map(|&i| ids[i as usize].clone()).collect();
        c.put_batch(&row_ids, &named).unwrap();
    }

    /// Row-wise closeness. The teacher runs in eval mode, so a row's output
    /// does not depend on the other rows, but a forward on 2 rows need not
    /// be bit-identical to the same rows of a 4-row forward: oneDNN may
    /// block or reduce differently for another batch size. 1e-5 relative
    /// to the values' scale admits that and nothing more.
    fn assert_close(a: &Tensor, b: &Tensor, what: &str) {
        assert_eq!(a.size(), b.size(), "{what}");
        let diff = (a - b).abs().max().double_value(&[]);
        let scale = 1.0 + b.abs().max().double_value(&[]);
        assert!(diff <= 1e-5 * scale, "{what}: max |diff| {diff}");
    }

    fn assert_outputs_close(got: &TeacherOutputs, want: &TeacherOutputs) {
        assert_close(&got.pred_wp, &want.pred_wp, "pred_wp");
        assert_close(
            got.ib_input.as_ref().unwrap(),
            want.ib_input.as_ref().unwrap(),
            "ib_input",
        );
    }

    fn counts(c: &TeacherCache) -> (u64, u64, u64, u64) {
        let s = c.stats();
        (s.hits, s.misses, s.written, s.corrupt)
    }

    /// Rows 0 and 2 of 4 cached: the teacher runs on rows 1 and 3 only,
    /// they are stored, and the assembled outputs are the full batch's row
    /// by row; the counters count samples (2 hits, 2 misses). Then the
    /// batch is wholly cached: read without the teacher (nothing written),
    /// equal to the stored tensors exactly.
    #[test]
    fn partly_cached_batch_runs_the_teacher_on_the_missing_rows() {
        let (d, ids, x) = tiny();
        let full = d.teacher_outputs(&x).unwrap().unwrap();
        let dir = tempfile::tempdir().unwrap();
        let c = TeacherCache::open(dir.path(), &key()).unwrap();
        store_rows(&c, &ids, &full, &[0, 2]);
        assert_eq!(counts(&c), (0, 0, 2, 0));

        let got = teacher_from_cache(&d, &c, &ids, &x).unwrap().unwrap();
        assert_eq!(counts(&c), (2, 2, 4, 0));
        assert_outputs_close(&got, &full);
        // The cached rows are the stored ones, bit for bit.
        for r in [0, 2] {
            assert!(got.pred_wp.get(r).equal(&full.pred_wp.get(r)));
        }
        // Rows 1 and 3 are now stored, as computed.
        for r in [1usize, 3] {
            let e = c.get(&ids[r]).unwrap().expect("stored");
            assert_eq!((e[0].0.as_str(), e[1].0.as_str()), ("pred_wp", "ib_input"));
            assert!(e[0].1.equal(&got.pred_wp.get(r as i64)));
            assert!(e[1].1.equal(&got.ib_input.as_ref().unwrap().get(r as i64)));
        }
        assert_eq!(counts(&c), (4, 2, 4, 0));

        // (b) Wholly cached: no teacher (nothing written), the stored rows.
        let again = teacher_from_cache(&d, &c, &ids, &x).unwrap().unwrap();
        assert_eq!(counts(&c), (8, 2, 4, 0));
        assert!(again.pred_wp.equal(&got.pred_wp));
        assert!(
            again
                .ib_input
                .unwrap()
                .equal(got.ib_input.as_ref().unwrap())
        );
    }

    /// (c) A cached row inconsistent with the others (another shape) is
    /// counted corrupt, deleted and recomputed; a lone cached row that does
    /// not fit the live rows, and a wholly cached batch without the
    /// variant's `ib_input`, are withdrawn and the batch computed live.
    #[test]
    fn inconsistent_cached_rows_are_recomputed() {
        let (d, ids, x) = tiny();
        let full = d.teacher_outputs(&x).unwrap().unwrap();
        let dir = tempfile::tempdir().unwrap();
        let c = TeacherCache::open(dir.path(), &key()).unwrap();
        store_rows(&c, &ids, &full, &[0, 1, 2]);
        let bad_wp = Tensor::zeros([5, 2], (Kind::Float, Device::Cpu));
        let ib3 = full.ib_input.as_ref().unwrap().get(3);
        c.put(&ids[3], &[("pred_wp", &bad_wp), ("ib_input", &ib3)])
            .unwrap();
        let got = teacher_from_cache(&d, &c, &ids, &x).unwrap().unwrap();
        assert_eq!(counts(&c), (3, 1, 5, 1));
        assert_outputs_close(&got, &full);
        assert_eq!(c.get(&ids[3]).unwrap().unwrap()[0].1.size(), [4, 2]);

        // A lone cached row of the wrong shape: withdrawn, batch live.
        let dir = tempfile::tempdir().unwrap();
        let c = TeacherCache::open(dir.path(), &key()).unwrap();
        let ib0 = full.ib_input.as_ref().unwrap().get(0);
        c.put(&ids[0], &[("pred_wp", &bad_wp), ("ib_input", &ib0)])
            .unwrap();
        let got = teacher_from_cache(&d, &c, &ids, &x).unwrap().unwrap();
        assert_eq!(counts(&c), (0, 4, 5, 1));
        assert_outputs_close(&got, &full);
        assert_eq!(c.get(&ids[0]).unwrap().unwrap()[0].1.size(), [4, 2]);

        // Wholly cached without `ib_input`: withdrawn, batch live.
        let dir = tempfile::tempdir().unwrap();
        let c = TeacherCache::open(dir.path(), &key()).unwrap();
        c.put_batch(&ids, &[("pred_wp", &full.pred_wp)]).unwrap();
        let got = teacher_from_cache(&d, &c, &ids, &x).unwrap().unwrap();
        assert_eq!(counts(&c), (0, 4, 8, 4));
        assert_outputs_close(&got, &full);
        assert_eq!(c.get(&ids[2]).unwrap().unwrap().len(), 2);
    }
}
