//! `expert_assessment/NNNNN.npz` (docs/data.md, "A clip on disk"): a zip
//! (stored or deflate, zip64 extras tolerated) holding `arr_0.npy`, whose
//! array is concat[expert latent feature (1536), value, discrete action
//! index]. Parsed for real: zip central directory, local header, npy v1–v3
//! header, little/big-endian f4/f8 data.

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
fn u64le(b: &[u8], at: usize) -> Option<u64> {
    Some(u64::from_le_bytes(b.get(at..at + 8)?.try_into().ok()?))
}

/// Extracts one member of a zip archive held in memory. `what` names the
/// archive in errors.
pub fn zip_member(zip: &[u8], name: &str, path: &Path) -> Result<Vec<u8>> {
    // End of central directory: signature 0x06054b50 within the last 64 KiB + 22.
    let min = zip.len().saturating_sub(22 + 65535);
    let eocd = (min..=zip.len().saturating_sub(22))
        .rev()
        .find(|&i| u32le(zip, i) == Some(0x0605_4b50))
        .ok_or_else(|| bad(path, "zip", "no end-of-central-directory record"))?;
    let entries = u16le(zip, eocd + 10).unwrap_or(0) as usize;
    let mut cd = u32le(zip, eocd + 16).unwrap_or(u32::MAX) as u64;
    if cd == 0xFFFF_FFFF {
        // zip64 locator just before the EOCD.
        let loc = eocd
            .checked_sub(20)
            .filter(|&l| u32le(zip, l) == Some(0x0706_4b50))
            .ok_or_else(|| bad(path, "zip", "zip64 locator missing"))?;
        let rec = u64le(zip, loc + 8).ok_or_else(|| bad(path, "zip", "truncated"))? as usize;
        cd = u64le(zip, rec + 48).ok_or_else(|| bad(path, "zip", "truncated zip64 record"))?;
    }
    let mut at = cd as usize;
    for _ in 0..entries.max(1) {
        if u32le(zip, at) != Some(0x0201_4b50) {
            break;
        }
        let trunc = || bad(path, "zip", "truncated central directory");
        let method = u16le(zip, at + 10).ok_or_else(trunc)?;
        let mut csize = u32le(zip, at + 20).ok_or_else(trunc)? as u64;
        let mut usize_ = u32le(zip, at + 24).ok_or_else(trunc)? as u64;
        let nlen = u16le(zip, at + 28).ok_or_else(trunc)? as usize;
        let xlen = u16le(zip, at + 30).ok_or_else(trunc)? as usize;
        let clen = u16le(zip, at + 32).ok_or_else(trunc)? as usize;
        let mut local = u32le(zip, at + 42).ok_or_else(trunc)? as u64;
        let fname = zip.get(at + 46..at + 46 + nlen).ok_or_else(trunc)?;
        // zip64 extra field (id 1): the 0xFFFFFFFF fields, in order.
        let extra = zip
            .get(at + 46 + nlen..at + 46 + nlen + xlen)
            .ok_or_else(trunc)?;
        let mut e = 0;
        while e + 4 <= extra.len() {
            let id = u16le(extra, e).unwrap_or(0);
            let sz = u16le(extra, e + 2).unwrap_or(0) as usize;
            if id == 1 {
                let mut p = e + 4;
                for field in [&mut usize_, &mut csize, &mut local] {
                    if *field == 0xFFFF_FFFF {
                        *field = u64le(extra, p).ok_or_else(trunc)?;
                        p += 8;
                    }
                }
            }
            e += 4 + sz;
        }
        if fname == name.as_bytes() {
            let l = local as usize;
            if u32le(zip, l) != Some(0x0403_4b50) {
                return Err(bad(path, name, "bad local file header"));
            }
            let lnlen = u16le(zip, l + 26).ok_or_else(trunc)? as usize;
            let lxlen = u16le(zip, l + 28).ok_or_else(trunc)? as usize;
            let start = l + 30 + lnlen + lxlen;
            let data = zip
                .get(start..start + csize as usize)
                .ok_or_else(|| bad(path, name, "member data truncated"))?;
            return match method {
                0 => Ok(data.to_vec()),
                8 => {
                    let mut out = Vec::with_capacity(usize_ as usize);
                    flate2::read::DeflateDecoder::new(data)
                        .read_to_end(&mut out)
                        .map_err(|e| bad(path, name, format!("deflate: {e}")))?;
                    if out.len() as u64 != usize_ {
                        return Err(bad(path, name, "deflated size mismatch"));
                    }
                    Ok(out)
                }
                m => Err(bad(path, name, format!("unsupported zip method {m}"))),
            };
        }
        at += 46 + nlen + xlen + clen;
    }
    Err(bad(path, name, "member not in archive"))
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

/// Writes a one-member zip (stored, or raw-deflate when `deflate`).
pub fn zip_bytes(name: &str, data: &[u8], deflate: bool) -> Vec<u8> {
    let mut crc = flate2::Crc::new();
    crc.update(data);
    let crc = crc.sum();
    let body = if deflate {
        use std::io::Write;
        let mut e = flate2::write::DeflateEncoder::new(Vec::new(), flate2::Compression::fast());
        let _ = e.write_all(data);
        e.finish().unwrap_or_default()
    } else {
        data.to_vec()
    };
    let method: u16 = if deflate { 8 } else { 0 };
    let mut out = Vec::new();
    let put16 = |o: &mut Vec<u8>, v: u16| o.extend_from_slice(&v.to_le_bytes());
    let put32 = |o: &mut Vec<u8>, v: u32| o.extend_from_slice(&v.to_le_bytes());
    put32(&mut out, 0x0403_4b50);
    put16(&mut out, 20);
    put16(&mut out, 0);
    put16(&mut out, method);
    put32(&mut out, 0);
    put32(&mut out, crc);
    put32(&mut out, body.len() as u32);
    put32(&mut out, data.len() as u32);
    put16(&mut out, name.len() as u16);
    put16(&mut out, 0);
    out.extend_from_slice(name.as_bytes());
    out.extend_from_slice(&body);
    let cd = out.len() as u32;
    put32(&mut out, 0x0201_4b50);
    put16(&mut out, 20);
    put16(&mut out, 20);
    put16(&mut out, 0);
    put16(&mut out, method);
    put32(&mut out, 0);
    put32(&mut out, crc);
    put32(&mut out, body.len() as u32);
    put32(&mut out, data.len() as u32);
    put16(&mut out, name.len() as u16);
    put16(&mut out, 0);
    put16(&mut out, 0);
    put16(&mut out, 0);
    put16(&mut out, 0);
    put32(&mut out, 0);
    put32(&mut out, 0);
    out.extend_from_slice(name.as_bytes());
    let cd_len = out.len() as u32 - cd;
    put32(&mut out, 0x0605_4b50);
    put16(&mut out, 0);
    put16(&mut out, 0);
    put16(&mut out, 1);
    put16(&mut out, 1);
    put32(&mut out, cd_len);
    put32(&mut out, cd);
    put16(&mut out, 0);
    out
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
}
