//! `expert_assessment/NNNNN.npz` (docs/data.md, "A clip on disk"): a zip
//! (stored or deflate, zip64 extras tolerated) holding `arr_0.npy`, whose
//! array is concat[expert latent feature (1536), value, discrete action
//! index]. The archive is read with the `zip` crate (stored or deflate,
//! zip64 as numpy's `savez` writes it, CRC-32 checked); the npy member
//! (v1–v3 header, little/big-endian f4/f8 data) by [`parse_npy`] here:
//! `npyz` parses the header dictionary with a general Python-literal
//! parser that costs ~18 µs a file, 7× this whole read, on the loader's
//! path (five npz files a sample; docs/data.md, "A clip on disk").

use std::io::Read;
use std::path::Path;

use crate::error::{Error, Result, SkipReason};

/// Length of the expert latent feature.
pub use bkd_core::tcp_io::FEATURE_DIM;

/// One frame's expert assessment.
#[derive(Debug, Clone, PartialEq)]
pub struct ExpertAssessment {
    /// The 1536-d expert latent feature.
    pub feature: Vec<f32>,
    /// The expert value.
    pub value: f32,
    /// The expert's discrete action index (0..39).
    pub action_index: i64,
}

fn bad(path: &Path, field: &str, detail: impl Into<String>) -> Error {
    Error::invalid(SkipReason::ExpertCorrupt, path, field, detail)
}

fn u16le(b: &[u8], at: usize) -> Option<u16> {
    Some(u16::from_le_bytes(b.get(at..at + 2)?.try_into().ok()?))
}
fn u32le(b: &[u8], at: usize) -> Option<u32> {
    Some(u32::from_le_bytes(b.get(at..at + 4)?.try_into().ok()?))
}

/// Extracts one member of a zip archive held in memory (the `zip` crate:
/// stored or deflate, zip64, CRC-32 checked). `path` names the archive in
/// errors: `zip` for a damaged archive, the member's name for a missing or
/// damaged member.
pub fn zip_member(zip: &[u8], name: &str, path: &Path) -> Result<Vec<u8>> {
    let mut archive = zip::ZipArchive::new(std::io::Cursor::new(zip))
        .map_err(|e| bad(path, "zip", e.to_string()))?;
    let mut member = archive.by_name(name).map_err(|e| match e {
        zip::result::ZipError::FileNotFound => bad(path, name, "member not in archive"),
        e => bad(path, name, e.to_string()),
    })?;
    let mut out = Vec::with_capacity(member.size() as usize);
    member
        .read_to_end(&mut out)
        .map_err(|e| bad(path, name, e.to_string()))?;
    Ok(out)
}

/// Parses a `.npy` file holding a float array (f4 or f8, either byte order,
/// C order); returns the values flattened as `f32` and the shape.
pub fn parse_npy(b: &[u8], path: &Path) -> Result<(Vec<f32>, Vec<usize>)> {
    if b.len() < 10 || &b[..6] != b"\x93NUMPY" {
        return Err(bad(path, "npy", "bad magic"));
    }
    let (hlen, hstart) = match b[6] {
        1 => (u16le(b, 8).unwrap_or(0) as usize, 10),
        2 | 3 => (
            u32le(b, 8).ok_or_else(|| bad(path, "npy", "truncated header"))? as usize,
            12,
        ),
        v => return Err(bad(path, "npy", format!("unsupported version {v}"))),
    };
    let header = b
        .get(hstart..hstart + hlen)
        .ok_or_else(|| bad(path, "npy", "truncated header"))?;
    let header = std::str::from_utf8(header).map_err(|_| bad(path, "npy", "header not text"))?;
    let field = |key: &str| -> Option<&str> {
        let k = header.find(&format!("'{key}'"))?;
        let rest = &header[k + key.len() + 2..];
        let rest = rest[rest.find(':')? + 1..].trim_start();
        Some(rest)
    };
    let descr = field("descr").ok_or_else(|| bad(path, "descr", "missing"))?;
    let descr = descr
        .strip_prefix('\'')
        .and_then(|d| d.split('\'').next())
        .ok_or_else(|| bad(path, "descr", "not a string"))?;
    if field("fortran_order").is_some_and(|f| f.starts_with("True")) {
        return Err(bad(path, "fortran_order", "Fortran order not supported"));
    }
    let shape_s = field("shape").ok_or_else(|| bad(path, "shape", "missing"))?;
    let shape_s = shape_s
        .strip_prefix('(')
        .and_then(|s| s.split(')').next())
        .ok_or_else(|| bad(path, "shape", "not a tuple"))?;
    let shape = shape_s
        .split(',')
        .map(str::trim)
        .filter(|s| !s.is_empty())
        .map(|s| s.parse::<usize>())
        .collect::<std::result::Result<Vec<_>, _>>()
        .map_err(|_| bad(path, "shape", format!("bad shape ({shape_s})")))?;
    let n: usize = shape.iter().product();
    let (big, kind) = match descr.as_bytes() {
        [b'<' | b'|' | b'=', rest @ ..] => (false, rest),
        [b'>', rest @ ..] => (true, rest),
        _ => return Err(bad(path, "descr", format!("unsupported dtype '{descr}'"))),
    };
    let data = &b[hstart + hlen..];
    let vals: Vec<f32> = match kind {
        b"f4" => {
            let d = data
                .get(..n * 4)
                .ok_or_else(|| bad(path, "npy", "data truncated"))?;
            d.chunks_exact(4)
                .map(|c| {
                    let a: [u8; 4] = c.try_into().unwrap_or_default();
                    if big {
                        f32::from_be_bytes(a)
                    } else {
                        f32::from_le_bytes(a)
                    }
                })
                .collect()
        }
        b"f8" => {
            let d = data
                .get(..n * 8)
                .ok_or_else(|| bad(path, "npy", "data truncated"))?;
            d.chunks_exact(8)
                .map(|c| {
                    let a: [u8; 8] = c.try_into().unwrap_or_default();
                    (if big {
                        f64::from_be_bytes(a)
                    } else {
                        f64::from_le_bytes(a)
                    }) as f32
                })
                .collect()
        }
        _ => return Err(bad(path, "descr", format!("unsupported dtype '{descr}'"))),
    };
    Ok((vals, shape))
}

/// Reads an expert assessment; `Ok(None)` when the file does not exist.
pub fn read_expert(path: &Path) -> Result<Option<ExpertAssessment>> {
    let raw = match std::fs::read(path) {
        Ok(r) => r,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
        Err(e) => {
            return Err(Error::Io {
                path: path.to_path_buf(),
                source: e,
            });
        }
    };
    let npy = zip_member(&raw, "arr_0.npy", path)?;
    let (v, _shape) = parse_npy(&npy, path)?;
    if v.len() < FEATURE_DIM + 2 {
        return Err(bad(
            path,
            "arr_0",
            format!("{} values, expected ≥ {}", v.len(), FEATURE_DIM + 2),
        ));
    }
    let a = v[FEATURE_DIM + 1];
    if !a.is_finite() || a.fract() != 0.0 || a < 0.0 || a >= bkd_tcp::actions::NUM_ACTIONS as f32 {
        return Err(bad(
            path,
            "arr_0[1537]",
            format!("action index {a} not in 0..39"),
        ));
    }
    Ok(Some(ExpertAssessment {
        feature: v[..FEATURE_DIM].to_vec(),
        value: v[FEATURE_DIM],
        action_index: a as i64,
    }))
}

/// Writes an npy v1 `<f4` 1-d array (used by the fixtures and tests).
pub fn npy_bytes_f32(v: &[f32]) -> Vec<u8> {
    let mut h = format!(
        "{{'descr': '<f4', 'fortran_order': False, 'shape': ({},), }}",
        v.len()
    );
    while (10 + h.len() + 1) % 64 != 0 {
        h.push(' ');
    }
    h.push('\n');
    let mut out = b"\x93NUMPY\x01\x00".to_vec();
    out.extend_from_slice(&(h.len() as u16).to_le_bytes());
    out.extend_from_slice(h.as_bytes());
    for x in v {
        out.extend_from_slice(&x.to_le_bytes());
    }
    out
}

/// Writes a one-member zip (stored, or deflate when `deflate`).
pub fn zip_bytes(name: &str, data: &[u8], deflate: bool) -> Vec<u8> {
    use std::io::Write;
    let method = if deflate {
        zip::CompressionMethod::Deflated
    } else {
        zip::CompressionMethod::Stored
    };
    let mut w = zip::ZipWriter::new(std::io::Cursor::new(Vec::new()));
    let opts = zip::write::SimpleFileOptions::default().compression_method(method);
    let written = w
        .start_file(name, opts)
        .map_err(std::io::Error::other)
        .and_then(|()| w.write_all(data));
    debug_assert!(written.is_ok());
    w.finish().map(|c| c.into_inner()).unwrap_or_default()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn arr(action: f32) -> Vec<f32> {
        let mut v: Vec<f32> = (0..FEATURE_DIM).map(|i| i as f32 * 0.5).collect();
        v.push(-1.25);
        v.push(action);
        v
    }

    #[test]
    fn roundtrip_stored_and_deflate() {
        let dir = tempfile::tempdir().unwrap();
        for deflate in [false, true] {
            let p = dir.path().join(format!("{deflate}.npz"));
            std::fs::write(
                &p,
                zip_bytes("arr_0.npy", &npy_bytes_f32(&arr(25.0)), deflate),
            )
            .unwrap();
            let e = read_expert(&p).unwrap().unwrap();
            assert_eq!(e.action_index, 25);
            assert_eq!(e.value, -1.25);
            assert_eq!(e.feature[3], 1.5);
        }
        assert!(
            read_expert(&dir.path().join("absent.npz"))
                .unwrap()
                .is_none()
        );
    }

    #[test]
    fn f8_and_corrupt() {
        let dir = tempfile::tempdir().unwrap();
        // f8 big-endian npy by hand.
        let v = arr(3.0);
        let mut h = format!(
            "{{'descr': '>f8', 'fortran_order': False, 'shape': ({},), }}",
            v.len()
        );
        h.push('\n');
        let mut npy = b"\x93NUMPY\x01\x00".to_vec();
        npy.extend_from_slice(&(h.len() as u16).to_le_bytes());
        npy.extend_from_slice(h.as_bytes());
        for x in &v {
            npy.extend_from_slice(&(*x as f64).to_be_bytes());
        }
        let p = dir.path().join("f8.npz");
        std::fs::write(&p, zip_bytes("arr_0.npy", &npy, true)).unwrap();
        assert_eq!(read_expert(&p).unwrap().unwrap().action_index, 3);
        // Truncated archive.
        let full = zip_bytes("arr_0.npy", &npy_bytes_f32(&arr(1.0)), false);
        std::fs::write(&p, &full[..full.len() / 2]).unwrap();
        let e = read_expert(&p).unwrap_err();
        assert_eq!(e.skip_reason(), Some(SkipReason::ExpertCorrupt));
        // Bad action index.
        std::fs::write(
            &p,
            zip_bytes("arr_0.npy", &npy_bytes_f32(&arr(40.0)), false),
        )
        .unwrap();
        assert!(
            read_expert(&p)
                .unwrap_err()
                .to_string()
                .contains("action index")
        );
    }

    /// Archives laid out as numpy's `savez` writes them (Python's
    /// `zipfile`, member opened with `force_zip64=True`: zip64 extra fields
    /// in the local and central headers), one deflated `<f4`, one stored
    /// `>f8` (written by the script in `tests/data/README.md`).
    #[test]
    fn reads_numpy_layout_archives() {
        for name in ["zip64_deflate.npz", "zip64_stored_f8be.npz"] {
            let p = Path::new(env!("CARGO_MANIFEST_DIR"))
                .join("tests/data")
                .join(name);
            let e = read_expert(&p).unwrap().unwrap();
            assert_eq!((e.action_index, e.value), (25, -1.25), "{name}");
            assert_eq!(e.feature, arr(25.0)[..FEATURE_DIM], "{name}");
        }
    }

    /// A flipped byte inside a stored member fails the CRC-32 check (the
    /// hand-written reader this replaced returned the damaged value).
    #[test]
    fn damaged_member_bytes_are_corrupt() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("x.npz");
        let mut b = zip_bytes("arr_0.npy", &npy_bytes_f32(&arr(2.0)), false);
        let mid = b.len() / 2;
        b[mid] ^= 0x40;
        std::fs::write(&p, &b).unwrap();
        let e = read_expert(&p).unwrap_err();
        assert_eq!(e.skip_reason(), Some(SkipReason::ExpertCorrupt), "{e}");
        assert!(e.to_string().contains("x.npz"), "{e}");
    }
}
