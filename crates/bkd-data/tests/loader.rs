//! The loader's data items: annotations parsed once per clip (the track
//! cache), and optional photometric augmentation that is off by default
//! and reproducible per (seed, epoch, sample).

use std::sync::Arc;

use bkd_data::fixtures::{ClipSpec, write_clip};
use bkd_data::{AugmentConfig, BevConfig, DataConfig, Dataset, ImageConfig, Loader, LoaderConfig};

fn cfg() -> DataConfig {
    DataConfig {
        image: ImageConfig {
            height: 32,
            width: 90,
            ..Default::default()
        },
        bev: BevConfig {
            size: 40,
            ..Default::default()
        },
        ..Default::default()
    }
}

fn images(loader: &Loader, epoch: u64) -> Vec<Vec<f32>> {
    let mut out = Vec::new();
    for b in loader.epoch(epoch) {
        let b = b.unwrap();
        for k in 0..b.len() as i64 {
            let t = b.image.get(k).flatten(0, -1);
            out.push(Vec::<f32>::try_from(&t).unwrap());
        }
    }
    out
}

#[test]
fn each_clip_is_parsed_once_across_epochs() {
    let dir = tempfile::tempdir().unwrap();
    for name in ["A", "B", "C"] {
        write_clip(
            dir.path(),
            name,
            &ClipSpec {
                frames: 30,
                ..Default::default()
            },
        )
        .unwrap();
    }
    let ds = Arc::new(Dataset::open(dir.path(), cfg()).unwrap());
    let loader = Loader::new(
        Arc::clone(&ds),
        LoaderConfig {
            batch_size: 4,
            workers: 3,
            ..Default::default()
        },
    )
    .unwrap();
    for e in 0..2 {
        assert_eq!(loader.epoch(e).map(|b| b.unwrap().len()).sum::<usize>(), 12);
    }
    // Three clips, three track builds over two epochs and 24 samples.
    assert_eq!(ds.tracks.builds(), 3);
    // A cache too small for one clip still works (rebuilding as needed).
    let mut small = cfg();
    small.track_cache_frames = 1;
    let ds2 = Arc::new(Dataset::open(dir.path(), small).unwrap());
    let l2 = Loader::new(
        Arc::clone(&ds2),
        LoaderConfig {
            batch_size: 4,
            shuffle: false,
            ..Default::default()
        },
    )
    .unwrap();
    assert_eq!(images(&l2, 0), images(&loader_unshuffled(&ds), 0));
}

fn loader_unshuffled(ds: &Arc<Dataset>) -> Loader {
    Loader::new(
        Arc::clone(ds),
        LoaderConfig {
            batch_size: 4,
            shuffle: false,
            ..Default::default()
        },
    )
    .unwrap()
}

#[test]
fn augmentation_is_off_by_default_and_reproducible() {
    let dir = tempfile::tempdir().unwrap();
    write_clip(
        dir.path(),
        "A",
        &ClipSpec {
            frames: 34,
            ..Default::default()
        },
    )
    .unwrap();
    assert!(!DataConfig::default().augment.enabled);
    let plain = Arc::new(Dataset::open(dir.path(), cfg()).unwrap());
    let mut c = cfg();
    // Far along upstream's ramp, so that every operation fires.
    c.augment = AugmentConfig {
        enabled: true,
        seed: 7,
        reads_per_iteration: 1e-3,
        ..Default::default()
    };
    let aug = Arc::new(Dataset::open(dir.path(), c.clone()).unwrap());
    let lc = LoaderConfig {
        batch_size: 3,
        workers: 2,
        shuffle: false,
        ..Default::default()
    };
    let (lp, la) = (
        Loader::new(Arc::clone(&plain), lc.clone()).unwrap(),
        Loader::new(
            Arc::clone(&aug),
            LoaderConfig {
                workers: 3,
                ..lc.clone()
            },
        )
        .unwrap(),
    );
    let (p0, a0, a0_again, a1) = (
        images(&lp, 0),
        images(&la, 0),
        images(&la, 0),
        images(&la, 1),
    );
    assert_eq!(p0.len(), 8);
    assert_eq!(
        a0, a0_again,
        "same seed and epoch, any worker count: same images"
    );
    assert_ne!(a0, p0, "augmented");
    assert_ne!(a0, a1, "epochs differ");
    assert!(a0.iter().flatten().all(|v| v.is_finite()));
    // `get` (validation, dump) never augments.
    assert_eq!(aug.get(0).unwrap().image, plain.get(0).unwrap().image);
    // Another seed, other images.
    c.augment.seed = 8;
    let other = Loader::new(Arc::new(Dataset::open(dir.path(), c).unwrap()), lc).unwrap();
    assert_ne!(images(&other, 0), a0);
}

/// Cache counters belong to a run: a train and a validation loader in one
/// process, built at the same time and read interleaved, each report only
/// their own samples' lookups.
#[test]
fn two_loaders_count_their_own_cache_lookups() {
    let dir = tempfile::tempdir().unwrap();
    let spec = ClipSpec {
        frames: 30,
        width: 160,
        height: 90,
        ..Default::default()
    };
    let train_clip = write_clip(dir.path(), "Train", &spec).unwrap();
    let val_clip = write_clip(dir.path(), "Val", &spec).unwrap();
    let mut c = cfg();
    c.image.image_path = bkd_data::ImagePath::Cached;
    // Only the training clip is prepared: its images hit, validation's fall back.
    let rep =
        bkd_data::cache::prepare_dirs(std::slice::from_ref(&train_clip), &c.image, &|_, _| {})
            .unwrap();
    assert_eq!(rep.written, 30);
    let train = Arc::new(Dataset::from_dirs(&[train_clip], c.clone()).unwrap());
    let val = Arc::new(Dataset::from_dirs(&[val_clip], c).unwrap());
    let lc = LoaderConfig {
        batch_size: 1,
        workers: 2,
        ..Default::default()
    };
    let (lt, lv) = (
        Loader::new(train, lc.clone()).unwrap(),
        Loader::new(val, lc).unwrap(),
    );
    let (mut et, mut ev) = (lt.epoch(0), lv.epoch(0));
    loop {
        let (a, b) = (et.next(), ev.next());
        if a.is_none() && b.is_none() {
            break;
        }
        a.into_iter().chain(b).for_each(|r| {
            r.unwrap();
        });
    }
    let (rt, rv) = (et.report().cache, ev.report().cache);
    assert_eq!(
        rt,
        bkd_data::CacheCounters {
            hits: 4,
            ..Default::default()
        }
    );
    assert_eq!(
        rv,
        bkd_data::CacheCounters {
            missing: 4,
            ..Default::default()
        }
    );
    // A second epoch starts its own count.
    let mut e1 = lt.epoch(1);
    for b in e1.by_ref() {
        b.unwrap();
    }
    assert_eq!(e1.report().cache.hits, 4);
    assert!(e1.report().to_string().contains("image cache: 4 hit"));
}
