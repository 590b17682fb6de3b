//! The teacher-output cache (`docs/training.md`, "Teacher-cache format").
//!
//! With deterministic inputs (no augmentation) the frozen teacher's outputs
//! for a sample never change, so the loop computes the ones the objective
//! needs (the teacher's `pred_wp`, T×2, and the IB tap input) once per
//! sample and stores them here; later epochs and later runs read them.
//!
//! Layout: `DIR/key.json` (the [`CacheKey`]: format version, hash of the
//! teacher's weights file, the data/image/tap config as JSON) and one file
//! per sample, `DIR/entries/XX/<hash of the sample id>.bkdc`, holding the
//! key's digest, the sample id, the named tensors (without the batch
//! dimension) and an XXH3-64 checksum of everything before it.
//!
//! Validity: opening a folder whose `key.json` differs (another teacher, or
//! another data config) removes its entries and counts them as stale; an
//! entry whose key digest or sample id does not match, or whose checksum or
//! structure is wrong, is counted (stale / corrupt), deleted and reported
//! as a miss, so the loop recomputes and rewrites it. Nothing invalid is
//! ever returned. Entries are written to a temporary file and renamed into
//! place (readers never see a partial file); they are not fsynced — a
//! crash can at worst leave a damaged entry, which the checksum catches.
//!
//! A batch is looked up row by row ([`TeacherCache::get_rows`]): the loop
//! runs the teacher only on the rows the cache does not hold
//! (`crate::train`). The `hits` / `misses` counters count samples.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

use bkd_data::SampleId;
use serde::{Deserialize, Serialize};
use tch::{Device, Kind, Tensor};

use crate::state::{hash_file, write_atomic};
use crate::{Error, Result};

/// Version of the entry layout (part of the key).
pub const CACHE_FORMAT: u32 = 1;
const MAGIC: &[u8; 8] = b"BKDTC\0\0\x01";
const KEY_FILE: &str = "key.json";
const ENTRIES: &str = "entries";

/// What the cached values depend on.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CacheKey {
    /// [`CACHE_FORMAT`].
    pub format: u32,
    /// XXH3-128 of the teacher's weights file, hex.
    pub teacher: String,
    /// Everything else the outputs depend on (the data and image config,
    /// the tap, …), serialised.
    pub config: serde_json::Value,
}

impl CacheKey {
    /// A key from a teacher-weights hash and any serialisable config.
    pub fn new(teacher_hash: u128, config: &impl Serialize) -> Result<Self> {
        let config = serde_json::to_value(config).map_err(|e| Error::Cache {
            path: PathBuf::new(),
            detail: format!("config does not serialise: {e}"),
        })?;
        Ok(CacheKey {
            format: CACHE_FORMAT,
            teacher: format!("{teacher_hash:032x}"),
            config,
        })
    }

    /// A key for the teacher weights at `weights` (their bytes hashed).
    pub fn for_teacher_file(weights: &Path, config: &impl Serialize) -> Result<Self> {
        Self::new(hash_file(weights)?, config)
    }

    /// XXH3-128 of the key's JSON (`serde_json::Value` maps are sorted, so
    /// this is canonical).
    pub fn digest(&self) -> u128 {
        let json = serde_json::to_vec(self).expect("a CacheKey serialises");
        xxhash_rust::xxh3::xxh3_128(&json)
    }
}

/// Counters since the cache was opened. `hits` and `misses` count
/// samples (one per row of a batch looked up), not batches.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct CacheStats {
    /// Samples read, valid and returned.
    pub hits: u64,
    /// Samples not returned: absent, stale, damaged or inconsistent with
    /// the rest of their batch (the caller computes them).
    pub misses: u64,
    /// Entries written under another key, found and deleted (at `open` or
    /// on read).
    pub stale: u64,
    /// Entries damaged (checksum, structure, sample id), deleted.
    pub corrupt: u64,
    /// Entries written.
    pub written: u64,
}

/// An open teacher-output cache (shareable between threads).
#[derive(Debug)]
pub struct TeacherCache {
    dir: PathBuf,
    key: CacheKey,
    digest: u128,
    hits: AtomicU64,
    misses: AtomicU64,
    stale: AtomicU64,
    corrupt: AtomicU64,
    written: AtomicU64,
}

fn count_files(dir: &Path) -> u64 {
    let Ok(rd) = std::fs::read_dir(dir) else {
        return 0;
    };
    rd.flatten()
        .map(|e| {
            if e.file_type().map(|t| t.is_dir()).unwrap_or(false) {
                count_files(&e.path())
            } else {
                1
            }
        })
        .sum()
}

fn kind_code(k: Kind) -> Option<u8> {
    Some(match k {
        Kind::Float => 0,
        Kind::Half => 1,
        Kind::BFloat16 => 2,
        Kind::Double => 3,
        Kind::Int64 => 4,
        _ => return None,
    })
}

fn code_kind(c: u8) -> Option<Kind> {
    Some(match c {
        0 => Kind::Float,
        1 => Kind::Half,
        2 => Kind::BFloat16,
        3 => Kind::Double,
        4 => Kind::Int64,
        _ => return None,
    })
}

/// A little-endian reader over an entry's bytes; `None` past the end.
struct Cursor<'a>(&'a [u8]);

impl<'a> Cursor<'a> {
    fn take(&mut self, n: usize) -> Option<&'a [u8]> {
        if self.0.len() < n {
            return None;
        }
        let (a, b) = self.0.split_at(n);
        self.0 = b;
        Some(a)
    }
    fn u8(&mut self) -> Option<u8> {
        Some(self.take(1)?[0])
    }
    fn u32(&mut self) -> Option<u32> {
        Some(u32::from_le_bytes(self.take(4)?.try_into().ok()?))
    }
    fn u64(&mut self) -> Option<u64> {
        Some(u64::from_le_bytes(self.take(8)?.try_into().ok()?))
    }
    fn i64(&mut self) -> Option<i64> {
        Some(i64::from_le_bytes(self.take(8)?.try_into().ok()?))
    }
    fn u128(&mut self) -> Option<u128> {
        Some(u128::from_le_bytes(self.take(16)?.try_into().ok()?))
    }
}

enum Parsed {
    Ok(Vec<(String, Tensor)>),
    Stale,
    Corrupt,
}

/// A batch's lookup ([`TeacherCache::get_rows`]): which rows the cache
/// holds, their tensors stacked, and which rows the caller must compute.
#[derive(Debug)]
pub struct Rows {
    /// Indices (into the batch) of the rows read from the cache, ascending.
    pub hit: Vec<usize>,
    /// Indices of the rows not returned (absent, stale, damaged or
    /// inconsistent), ascending.
    pub missing: Vec<usize>,
    /// The hit rows' tensors stacked along a new first dimension, in `hit`
    /// order (row `k` is batch row `hit[k]`), on the requested device;
    /// empty when nothing hit. Every hit row has the same names, in the
    /// same order, with the same shapes and dtypes.
    pub tensors: Vec<(String, Tensor)>,
}

/// Names, shapes and dtypes of a row's tensors.
fn signature(row: &[(String, Tensor)]) -> Vec<(&str, Vec<i64>, Kind)> {
    row.iter()
        .map(|(n, t)| (n.as_str(), t.size(), t.kind()))
        .collect()
}

impl TeacherCache {
    /// Opens (creating) the cache folder `dir` for `key`. A folder made for
    /// another key is emptied (its entries counted as stale).
    pub fn open(dir: &Path, key: &CacheKey) -> Result<Self> {
        std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
        let key_path = dir.join(KEY_FILE);
        let current = std::fs::read_to_string(&key_path)
            .ok()
            .and_then(|t| serde_json::from_str::<CacheKey>(&t).ok());
        let mut stale = 0;
        if current.as_ref() != Some(key) {
            let entries = dir.join(ENTRIES);
            stale = count_files(&entries);
            if entries.exists() {
                std::fs::remove_dir_all(&entries).map_err(|e| Error::io(&entries, e))?;
            }
            let json = serde_json::to_vec_pretty(key).expect("a CacheKey serialises");
            write_atomic(&key_path, &json)?;
        }
        Ok(TeacherCache {
            dir: dir.to_path_buf(),
            digest: key.digest(),
            key: key.clone(),
            hits: AtomicU64::new(0),
            misses: AtomicU64::new(0),
            stale: AtomicU64::new(stale),
            corrupt: AtomicU64::new(0),
            written: AtomicU64::new(0),
        })
    }

    /// The cache folder.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// The key.
    pub fn key(&self) -> &CacheKey {
        &self.key
    }

    /// The counters.
    pub fn stats(&self) -> CacheStats {
        CacheStats {
            hits: self.hits.load(Ordering::Relaxed),
            misses: self.misses.load(Ordering::Relaxed),
            stale: self.stale.load(Ordering::Relaxed),
            corrupt: self.corrupt.load(Ordering::Relaxed),
            written: self.written.load(Ordering::Relaxed),
        }
    }

    fn id_json(id: &SampleId) -> Vec<u8> {
        serde_json::to_vec(id).expect("a SampleId serialises")
    }

    /// The entry file of a sample.
    pub fn entry_path(&self, id: &SampleId) -> PathBuf {
        let h = xxhash_rust::xxh3::xxh3_128(&Self::id_json(id));
        let hex = format!("{h:032x}");
        self.dir
            .join(ENTRIES)
            .join(&hex[..2])
            .join(format!("{hex}.bkdc"))
    }

    fn parse(&self, id: &SampleId, bytes: &[u8]) -> Parsed {
        if bytes.len() < 8 {
            return Parsed::Corrupt;
        }
        let (body, sum) = bytes.split_at(bytes.len() - 8);
        let sum = u64::from_le_bytes(sum.try_into().expect("8 bytes"));
        if xxhash_rust::xxh3::xxh3_64(body) != sum {
            return Parsed::Corrupt;
        }
        let mut c = Cursor(body);
        let parsed = (|| -> Option<Parsed> {
            if c.take(8)? != MAGIC {
                return Some(Parsed::Corrupt);
            }
            if c.u128()? != self.digest {
                return Some(Parsed::Stale);
            }
            let n = c.u32()? as usize;
            if c.take(n)? != Self::id_json(id).as_slice() {
                return Some(Parsed::Corrupt);
            }
            let count = c.u32()? as usize;
            let mut out = Vec::with_capacity(count.min(64));
            for _ in 0..count {
                let n = c.u32()? as usize;
                let name = String::from_utf8(c.take(n)?.to_vec()).ok()?;
                let kind = code_kind(c.u8()?)?;
                let ndim = c.u32()? as usize;
                if ndim > 16 {
                    return None;
                }
                let dims = (0..ndim).map(|_| c.i64()).collect::<Option<Vec<_>>>()?;
                if dims.iter().any(|d| *d < 0) {
                    return None;
                }
                let numel: i64 = dims.iter().product();
                let nbytes = c.u64()? as usize;
                if nbytes != numel as usize * kind.elt_size_in_bytes() {
                    return None;
                }
                let data = c.take(nbytes)?;
                let t = Tensor::f_from_data_size(data, &dims, kind).ok()?;
                out.push((name, t));
            }
            if !c.0.is_empty() {
                return None;
            }
            Some(Parsed::Ok(out))
        })();
        parsed.unwrap_or(Parsed::Corrupt)
    }

    /// Reads a sample's entry: its tensors (CPU), or `None` when absent,
    /// stale or damaged (the last two counted and the entry deleted).
    /// Counts no hit or miss.
    fn load(&self, id: &SampleId) -> Result<Option<Vec<(String, Tensor)>>> {
        let p = self.entry_path(id);
        let bytes = match std::fs::read(&p) {
            Ok(b) => b,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
            Err(e) => return Err(Error::io(&p, e)),
        };
        match self.parse(id, &bytes) {
            Parsed::Ok(t) => Ok(Some(t)),
            bad => {
                let counter = match bad {
                    Parsed::Stale => &self.stale,
                    _ => &self.corrupt,
                };
                counter.fetch_add(1, Ordering::Relaxed);
                let _ = std::fs::remove_file(&p);
                Ok(None)
            }
        }
    }

    /// The stored tensors of a sample (CPU), or `None` when absent, stale
    /// or damaged (the last two are counted and the entry deleted). One
    /// hit or one miss.
    pub fn get(&self, id: &SampleId) -> Result<Option<Vec<(String, Tensor)>>> {
        let got = self.load(id)?;
        let counter = if got.is_some() {
            &self.hits
        } else {
            &self.misses
        };
        counter.fetch_add(1, Ordering::Relaxed);
        Ok(got)
    }

    /// Stores a sample's tensors (any device; written as CPU, each its own
    /// dtype among f32/f16/bf16/f64/i64), replacing an existing entry.
    /// Refuses a non-finite value, naming the tensor.
    pub fn put(&self, id: &SampleId, tensors: &[(&str, &Tensor)]) -> Result<()> {
        let p = self.entry_path(id);
        let mut buf = Vec::new();
        buf.extend_from_slice(MAGIC);
        buf.extend_from_slice(&self.digest.to_le_bytes());
        let idj = Self::id_json(id);
        buf.extend_from_slice(&(idj.len() as u32).to_le_bytes());
        buf.extend_from_slice(&idj);
        buf.extend_from_slice(&(tensors.len() as u32).to_le_bytes());
        for (name, t) in tensors {
            let t = t.f_detach()?.f_to_device(Device::Cpu)?.f_contiguous()?;
            let code = kind_code(t.kind()).ok_or_else(|| Error::Cache {
                path: p.clone(),
                detail: format!("tensor '{name}': dtype {:?} not storable", t.kind()),
            })?;
            if t.is_floating_point()
                && t.numel() > 0
                && t.f_isfinite()?.f_all()?.f_int64_value(&[])? == 0
            {
                return Err(Error::NonFinite {
                    path: p.clone(),
                    tensor: name.to_string(),
                });
            }
            buf.extend_from_slice(&(name.len() as u32).to_le_bytes());
            buf.extend_from_slice(name.as_bytes());
            buf.push(code);
            let dims = t.size();
            buf.extend_from_slice(&(dims.len() as u32).to_le_bytes());
            for d in &dims {
                buf.extend_from_slice(&d.to_le_bytes());
            }
            let nbytes = t.numel() * t.kind().elt_size_in_bytes();
            buf.extend_from_slice(&(nbytes as u64).to_le_bytes());
            let start = buf.len();
            buf.resize(start + nbytes, 0);
            t.f_copy_data_u8(&mut buf[start..], t.numel())?;
        }
        let sum = xxhash_rust::xxh3::xxh3_64(&buf);
        buf.extend_from_slice(&sum.to_le_bytes());
        let parent = p.parent().expect("entry paths have a parent");
        std::fs::create_dir_all(parent).map_err(|e| Error::io(parent, e))?;
        bkd_core::atomic::write_no_sync(&p, &buf).map_err(|e| Error::io(&e.path, e.source))?;
        self.written.fetch_add(1, Ordering::Relaxed);
        Ok(())
    }

    /// Looks up every row of a batch: the rows held are returned stacked
    /// (on `device`), the others listed in [`Rows::missing`] for the caller
    /// to compute and [`TeacherCache::put_batch`]. Every sample counts one
    /// hit or one miss. The rows returned must agree in names, shapes and
    /// dtypes: the signature most rows share (the earliest on a tie) is
    /// kept, and a row that differs is counted corrupt, deleted and
    /// reported missing.
    pub fn get_rows(&self, ids: &[SampleId], device: Device) -> Result<Rows> {
        let mut loaded = Vec::with_capacity(ids.len());
        for id in ids {
            loaded.push(self.load(id)?);
        }
        // The signature most rows share (the earliest on a tie).
        let sigs: Vec<Option<_>> = loaded.iter().map(|r| r.as_deref().map(signature)).collect();
        let mut best: Option<(usize, usize)> = None; // (row, votes)
        for (i, s) in sigs.iter().enumerate() {
            let Some(s) = s else { continue };
            if best.is_some_and(|(b, _)| sigs[b].as_ref() == Some(s)) {
                continue;
            }
            let votes = sigs.iter().filter(|o| o.as_ref() == Some(s)).count();
            if best.is_none_or(|(_, v)| votes > v) {
                best = Some((i, votes));
            }
        }
        let reference = best.and_then(|(b, _)| sigs[b].clone());
        let (mut hit, mut missing) = (Vec::new(), Vec::new());
        for (i, s) in sigs.iter().enumerate() {
            match s {
                Some(s) if Some(s) == reference.as_ref() => hit.push(i),
                Some(_) => {
                    // Inconsistent with the batch: drop it, recompute.
                    self.corrupt.fetch_add(1, Ordering::Relaxed);
                    let _ = std::fs::remove_file(self.entry_path(&ids[i]));
                    missing.push(i);
                }
                None => missing.push(i),
            }
        }
        let mut tensors = Vec::new();
        if let Some(&first) = hit.first() {
            let names: Vec<String> = loaded[first]
                .as_ref()
                .expect("a hit row is loaded")
                .iter()
                .map(|(n, _)| n.clone())
                .collect();
            for (j, name) in names.into_iter().enumerate() {
                let parts: Vec<&Tensor> = hit
                    .iter()
                    .map(|&i| &loaded[i].as_ref().expect("a hit row is loaded")[j].1)
                    .collect();
                tensors.push((name, Tensor::f_stack(&parts, 0)?.f_to_device(device)?));
            }
        }
        self.hits.fetch_add(hit.len() as u64, Ordering::Relaxed);
        self.misses
            .fetch_add(missing.len() as u64, Ordering::Relaxed);
        Ok(Rows {
            hit,
            missing,
            tensors,
        })
    }

    /// Withdraws rows that [`TeacherCache::get_rows`] returned as hits but
    /// the caller found unusable (e.g. not matching the live teacher's
    /// outputs): each is counted corrupt, turned from a hit into a miss and
    /// its entry deleted.
    pub fn reject(&self, ids: &[SampleId]) {
        let n = ids.len() as u64;
        self.hits.fetch_sub(n, Ordering::Relaxed);
        self.misses.fetch_add(n, Ordering::Relaxed);
        self.corrupt.fetch_add(n, Ordering::Relaxed);
        for id in ids {
            let _ = std::fs::remove_file(self.entry_path(id));
        }
    }

    /// The tensors of a whole batch, stacked along a new first dimension
    /// (on `device`), or `None` when any sample is missing
    /// ([`TeacherCache::get_rows`], which the loop uses, returns the held
    /// rows of a partly cached batch too). Every sample is looked up and
    /// counted.
    pub fn get_batch(
        &self,
        ids: &[SampleId],
        device: Device,
    ) -> Result<Option<Vec<(String, Tensor)>>> {
        let rows = self.get_rows(ids, device)?;
        Ok(rows.missing.is_empty().then_some(rows.tensors))
    }

    /// Stores a batch: row `i` of every tensor (first dimension = batch)
    /// under `ids[i]`.
    pub fn put_batch(&self, ids: &[SampleId], tensors: &[(&str, &Tensor)]) -> Result<()> {
        for (name, t) in tensors {
            if t.dim() == 0 || t.size()[0] != ids.len() as i64 {
                return Err(Error::Cache {
                    path: self.dir.clone(),
                    detail: format!(
                        "put_batch: tensor '{name}' has shape {:?}, expected first dimension {}",
                        t.size(),
                        ids.len()
                    ),
                });
            }
        }
        let cpu: Vec<Tensor> = tensors
            .iter()
            .map(|(_, t)| t.f_detach()?.f_to_device(Device::Cpu))
            .collect::<std::result::Result<_, _>>()?;
        for (i, id) in ids.iter().enumerate() {
            let rows: Vec<Tensor> = cpu.iter().map(|t| t.get(i as i64)).collect();
            let named: Vec<(&str, &Tensor)> = tensors
                .iter()
                .zip(&rows)
                .map(|((n, _), t)| (*n, t))
                .collect();
            self.put(id, &named)?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn id(clip: &str, frame: usize) -> SampleId {
        SampleId {
            clip: clip.into(),
            frame,
        }
    }

    fn key(teacher: u128, h: u32) -> CacheKey {
        #[derive(Serialize)]
        struct Cfg {
            height: u32,
            tap: &'static str,
        }
        CacheKey::new(
            teacher,
            &Cfg {
                height: h,
                tap: "layer2",
            },
        )
        .unwrap()
    }

    fn sample(seed: i64) -> (Tensor, Tensor) {
        tch::manual_seed(seed);
        (
            Tensor::randn([4, 2], (Kind::Float, Device::Cpu)),
            Tensor::randn([96], (Kind::Float, Device::Cpu)),
        )
    }

    #[test]
    fn round_trip_is_bit_exact() {
        let dir = tempfile::tempdir().unwrap();
        let c = TeacherCache::open(dir.path(), &key(1, 64)).unwrap();
        let (wp, tap) = sample(3);
        let idx = Tensor::from_slice(&[3i64, 1]);
        assert!(c.get(&id("clip/a b", 7)).unwrap().is_none());
        c.put(
            &id("clip/a b", 7),
            &[("pred_wp", &wp), ("tap", &tap), ("idx", &idx)],
        )
        .unwrap();
        let got = c.get(&id("clip/a b", 7)).unwrap().unwrap();
        assert_eq!(got[0].0, "pred_wp");
        assert!(got[0].1.equal(&wp) && got[1].1.equal(&tap) && got[2].1.equal(&idx));
        assert!(c.get(&id("clip/a b", 8)).unwrap().is_none());
        let s = c.stats();
        assert_eq!(
            (s.hits, s.misses, s.written, s.stale, s.corrupt),
            (1, 2, 1, 0, 0)
        );
        // Reopened with the same key: still valid.
        let c = TeacherCache::open(dir.path(), &key(1, 64)).unwrap();
        assert!(c.get(&id("clip/a b", 7)).unwrap().is_some());
    }

    #[test]
    fn another_teacher_or_config_is_stale() {
        let dir = tempfile::tempdir().unwrap();
        let c = TeacherCache::open(dir.path(), &key(1, 64)).unwrap();
        let (wp, tap) = sample(1);
        for f in 0..3 {
            c.put(&id("c", f), &[("pred_wp", &wp), ("tap", &tap)])
                .unwrap();
        }
        let saved = std::fs::read(c.entry_path(&id("c", 0))).unwrap();
        // Another teacher: the folder is emptied, 3 stale.
        let c2 = TeacherCache::open(dir.path(), &key(2, 64)).unwrap();
        assert_eq!(c2.stats().stale, 3);
        assert!(c2.get(&id("c", 0)).unwrap().is_none());
        // An entry of the old key copied in (e.g. by another process) is
        // stale on read, deleted and rebuilt.
        let p = c2.entry_path(&id("c", 0));
        std::fs::create_dir_all(p.parent().unwrap()).unwrap();
        std::fs::write(&p, saved).unwrap();
        assert!(c2.get(&id("c", 0)).unwrap().is_none());
        assert_eq!(c2.stats().stale, 4);
        assert!(!p.exists());
        c2.put(&id("c", 0), &[("pred_wp", &wp)]).unwrap();
        assert!(c2.get(&id("c", 0)).unwrap().is_some());
        // Another data config (same teacher) is another key too.
        let c3 = TeacherCache::open(dir.path(), &key(2, 128)).unwrap();
        assert_eq!(c3.stats().stale, 1);
        assert_ne!(key(2, 64).digest(), key(2, 128).digest());
    }

    #[test]
    fn damaged_entries_are_detected_and_rebuilt() {
        let dir = tempfile::tempdir().unwrap();
        let c = TeacherCache::open(dir.path(), &key(1, 64)).unwrap();
        let (wp, tap) = sample(2);
        let s = id("c", 1);
        c.put(&s, &[("pred_wp", &wp), ("tap", &tap)]).unwrap();
        let p = c.entry_path(&s);
        let good = std::fs::read(&p).unwrap();
        // One flipped bit in the data.
        let mut bad = good.clone();
        bad[good.len() / 2] ^= 1;
        std::fs::write(&p, &bad).unwrap();
        assert!(c.get(&s).unwrap().is_none());
        // Truncated.
        std::fs::write(&p, &good[..good.len() - 9]).unwrap();
        assert!(c.get(&s).unwrap().is_none());
        // Empty.
        std::fs::write(&p, b"").unwrap();
        assert!(c.get(&s).unwrap().is_none());
        // Another sample's entry under this sample's name.
        c.put(&id("c", 2), &[("pred_wp", &wp)]).unwrap();
        std::fs::copy(c.entry_path(&id("c", 2)), &p).unwrap();
        assert!(c.get(&s).unwrap().is_none());
        assert_eq!(c.stats().corrupt, 4);
        c.put(&s, &[("pred_wp", &wp), ("tap", &tap)]).unwrap();
        assert!(c.get(&s).unwrap().unwrap()[1].1.equal(&tap));
    }

    #[test]
    fn refuses_non_finite_and_batches_round_trip() {
        let dir = tempfile::tempdir().unwrap();
        let c = TeacherCache::open(dir.path(), &key(1, 64)).unwrap();
        let nan = Tensor::from_slice(&[1.0f32, f32::NAN]);
        let e = c
            .put(&id("c", 0), &[("tap", &nan)])
            .unwrap_err()
            .to_string();
        assert!(e.contains("'tap'") && e.contains("non-finite"), "{e}");
        let ids = [id("c", 0), id("c", 1), id("d", 0)];
        tch::manual_seed(5);
        let wp = Tensor::randn([3, 4, 2], (Kind::Float, Device::Cpu));
        let tap = Tensor::randn([3, 10], (Kind::Float, Device::Cpu)).to_kind(Kind::BFloat16);
        assert!(c.get_batch(&ids, Device::Cpu).unwrap().is_none());
        c.put_batch(&ids, &[("pred_wp", &wp), ("tap", &tap)])
            .unwrap();
        let got = c.get_batch(&ids, Device::Cpu).unwrap().unwrap();
        assert!(got[0].1.equal(&wp) && got[1].1.equal(&tap));
        assert_eq!(got[1].1.kind(), Kind::BFloat16);
        let e = c.put_batch(&ids[..2], &[("pred_wp", &wp)]).unwrap_err();
        assert!(e.to_string().contains("'pred_wp'"));
    }

    /// `get_rows` on a batch with rows 0, 1 and 3 of 5 held, row 3 of
    /// another shape: rows 0 and 1 stacked in order, 2, 3 and 4 missing, a
    /// sample-counted 2 hits and 3 misses, row 3 corrupt and deleted.
    #[test]
    fn get_rows_returns_the_held_rows_and_counts_samples() {
        let dir = tempfile::tempdir().unwrap();
        let c = TeacherCache::open(dir.path(), &key(1, 64)).unwrap();
        let ids: Vec<SampleId> = (0..5).map(|f| id("c", f)).collect();
        tch::manual_seed(9);
        let wp = Tensor::randn([5, 4, 2], (Kind::Float, Device::Cpu));
        c.put_batch(&ids[..2], &[("pred_wp", &wp.narrow(0, 0, 2))])
            .unwrap();
        let odd = Tensor::zeros([3, 2], (Kind::Float, Device::Cpu));
        c.put(&ids[3], &[("pred_wp", &odd)]).unwrap();
        let rows = c.get_rows(&ids, Device::Cpu).unwrap();
        assert_eq!(
            (rows.hit.as_slice(), rows.missing.as_slice()),
            (&[0, 1][..], &[2, 3, 4][..])
        );
        assert_eq!(rows.tensors.len(), 1);
        assert!(rows.tensors[0].1.equal(&wp.narrow(0, 0, 2)));
        let s = c.stats();
        assert_eq!((s.hits, s.misses, s.corrupt), (2, 3, 1));
        assert!(!c.entry_path(&ids[3]).exists());
        // `get_batch` needs every row; it still counts each sample.
        assert!(c.get_batch(&ids, Device::Cpu).unwrap().is_none());
        assert_eq!((c.stats().hits, c.stats().misses), (4, 6));
    }
}
