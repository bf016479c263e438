//! NumPy `.npy` (format 1.0 written, 1.0–3.0 read), the one home of the format: headers for the
//! npz streams of `edit`, float32 files for the reconstruction outputs, and the reader behind
//! `{view}_extrinsic.npy` and those files.

use crate::error::{DataError, Result};
use std::path::Path;

/// The `.npy` header of a C-order array (64-byte aligned, version 1.0).
pub fn header(descr: &str, shape: &[usize]) -> Vec<u8> {
    let dims: Vec<String> = shape.iter().map(|d| d.to_string()).collect();
    let shape = if dims.len() == 1 { format!("({},)", dims[0]) } else { format!("({})", dims.join(", ")) };
    let mut dict = format!("{{'descr': '{descr}', 'fortran_order': False, 'shape': {shape}, }}");
    let total = 10 + dict.len() + 1;
    dict.push_str(&" ".repeat((64 - total % 64) % 64));
    dict.push('\n');
    let mut out = b"\x93NUMPY\x01\x00".to_vec();
    out.extend_from_slice(&(dict.len() as u16).to_le_bytes());
    out.extend_from_slice(dict.as_bytes());
    out
}

/// A parsed `.npy`: dtype string (`<f4`, `<u2`, `|u1`, …), shape, and the raw data bytes.
#[derive(Clone, Debug, PartialEq)]
pub struct Npy {
    pub descr: String,
    pub shape: Vec<usize>,
    pub data: Vec<u8>,
}

/// Parse `.npy` bytes; `path` names them in errors. The data must fill the shape (a longer
/// body is cut to it).
pub fn decode(buf: &[u8], path: &Path) -> Result<Npy> {
    let bad = |m: String| DataError::invalid(path, m);
    if buf.len() < 10 || &buf[..6] != b"\x93NUMPY" {
        return Err(bad("not an npy file".into()));
    }
    let (hl, off): (usize, usize) = if buf[6] == 1 {
        (u16::from_le_bytes([buf[8], buf[9]]) as usize, 10)
    } else {
        (buf.get(8..12).map_or(usize::MAX, |b| u32::from_le_bytes([b[0], b[1], b[2], b[3]]) as usize), 12)
    };
    let head = buf
        .get(off..off.saturating_add(hl))
        .and_then(|h| std::str::from_utf8(h).ok())
        .ok_or_else(|| bad("truncated npy header".into()))?;
    if head.contains("'fortran_order': True") {
        return Err(bad("Fortran-order arrays are not read; save C order".into()));
    }
    let descr = head
        .split("'descr': '")
        .nth(1)
        .and_then(|s| s.split('\'').next())
        .ok_or_else(|| bad("npy header has no descr".into()))?
        .to_string();
    let shape_s = head
        .split("'shape': (")
        .nth(1)
        .and_then(|s| s.split(')').next())
        .ok_or_else(|| bad("npy header has no shape".into()))?;
    let shape = shape_s
        .split(',')
        .map(str::trim)
        .filter(|s| !s.is_empty())
        .map(|s| s.parse().map_err(|_| bad(format!("npy shape `({shape_s})`"))))
        .collect::<Result<Vec<usize>>>()?;
    let item =
        descr.get(2..).and_then(|s| s.parse::<usize>().ok()).ok_or_else(|| bad(format!("npy descr `{descr}`")))?;
    let need = shape.iter().product::<usize>() * item;
    let body = &buf[off + hl..];
    if body.len() < need {
        return Err(bad(format!("truncated: shape {shape:?} of `{descr}` needs {need} bytes, found {}", body.len())));
    }
    Ok(Npy { descr, shape, data: body[..need].to_vec() })
}

/// Read a C-order little-endian float32 `.npy`: (shape, values).
pub fn read_f32(path: &Path) -> Result<(Vec<usize>, Vec<f32>)> {
    let buf = std::fs::read(path).map_err(|e| DataError::io(path, e))?;
    let a = decode(&buf, path)?;
    if a.descr != "<f4" {
        return Err(DataError::invalid(
            path,
            format!("expected a little-endian float32 array (`<f4`), found `{}`", a.descr),
        ));
    }
    Ok((a.shape, a.data.chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect()))
}

/// Write a float32 `.npy` atomically (temporary name, then rename).
pub fn write_f32(path: &Path, shape: &[usize], data: &[f32]) -> Result<()> {
    if shape.iter().product::<usize>() != data.len() {
        return Err(DataError::invalid(path, format!("{} values do not fill shape {shape:?}", data.len())));
    }
    let mut b = header("<f4", shape);
    b.extend(data.iter().flat_map(|v| v.to_le_bytes()));
    crate::atomic::write_bytes(path, &b)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_alignment_and_truncation() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("a.npy");
        write_f32(&p, &[2, 3], &[1.0, 2.0, 3.0, 4.0, 5.0, -6.5]).unwrap();
        assert_eq!(read_f32(&p).unwrap(), (vec![2, 3], vec![1.0, 2.0, 3.0, 4.0, 5.0, -6.5]));
        assert_eq!(header("|u1", &[7]).len() % 64, 0);
        let bytes = std::fs::read(&p).unwrap();
        let e = decode(&bytes[..bytes.len() - 1], &p).unwrap_err().to_string();
        assert!(e.contains("truncated") && e.contains("a.npy"), "{e}");
        assert!(write_f32(&p, &[4], &[1.0]).is_err());
        let u = decode(&[header("<u2", &[2]), vec![1, 0, 2, 0]].concat(), &p).unwrap();
        assert_eq!((u.descr.as_str(), u.shape, u.data), ("<u2", vec![2], vec![1, 0, 2, 0]));
    }
}
