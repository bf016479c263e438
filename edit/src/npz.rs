//! NumPy `.npz` (an uncompressed zip of `.npy` files, as `np.savez` writes) with one array
//! `arr_0`, written as a stream so that long episodes never sit in memory whole; and a reader.

use crate::{EditError, Result};
use std::io::{Read, Write};
use std::path::{Path, PathBuf};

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

/// Streams the elements of `arr_0` (C order) into `<path>.partial`, renamed on `finish`.
pub struct NpzWriter {
    path: PathBuf,
    tmp: PathBuf,
    zip: zip::ZipWriter<std::io::BufWriter<std::fs::File>>,
    remaining: usize,
    elem: usize,
}

impl NpzWriter {
    /// `descr` is `<u2` (uint16) or `|u1` (uint8).
    pub fn create(path: &Path, descr: &str, shape: &[usize]) -> Result<NpzWriter> {
        let elem = match descr {
            "<u2" => 2,
            "|u1" => 1,
            o => return Err(EditError::Failed(format!("npz: dtype {o} not supported"))),
        };
        let tmp = data::atomic::temp_path(path);
        data::atomic::ensure_parent(path)?;
        let f = std::fs::File::create(&tmp).map_err(|e| data::error::DataError::io(&tmp, e))?;
        let mut zip = zip::ZipWriter::new(std::io::BufWriter::with_capacity(1 << 20, f));
        let n: usize = shape.iter().product();
        let opt = zip::write::SimpleFileOptions::default().compression_method(zip::CompressionMethod::Stored).large_file(n * elem > (1 << 31));
        let ze = |e: zip::result::ZipError| EditError::Input(path.into(), format!("zip: {e}"));
        zip.start_file("arr_0.npy", opt).map_err(ze)?;
        zip.write_all(&header(descr, shape)).map_err(|e| data::error::DataError::io(path, e))?;
        Ok(NpzWriter { path: path.into(), tmp, zip, remaining: n, elem })
    }
    pub fn write_u16(&mut self, v: &[u16]) -> Result<()> {
        let b: Vec<u8> = v.iter().flat_map(|x| x.to_le_bytes()).collect();
        self.write_bytes(&b, v.len())
    }
    pub fn write_u8(&mut self, v: &[u8]) -> Result<()> {
        self.write_bytes(v, v.len())
    }
    fn write_bytes(&mut self, b: &[u8], n: usize) -> Result<()> {
        if n > self.remaining || b.len() != n * self.elem {
            return Err(EditError::Failed(format!("{}: more elements than the declared shape", self.path.display())));
        }
        self.remaining -= n;
        self.zip.write_all(b).map_err(|e| data::error::DataError::io(&self.path, e).into())
    }
    pub fn finish(self) -> Result<()> {
        if self.remaining != 0 {
            return Err(EditError::Failed(format!("{}: {} elements missing", self.path.display(), self.remaining)));
        }
        let w = self.zip.finish().map_err(|e| EditError::Input(self.path.clone(), format!("zip: {e}")))?;
        w.into_inner().map_err(|e| data::error::DataError::io(&self.path, e.into_error()))?.sync_all().map_err(|e| data::error::DataError::io(&self.path, e))?;
        std::fs::rename(&self.tmp, &self.path).map_err(|e| data::error::DataError::io(&self.path, e))?;
        Ok(())
    }
}

/// Read `arr_0` of an npz: (descr, shape, raw little-endian bytes).
pub fn read(path: &Path) -> Result<(String, Vec<usize>, Vec<u8>)> {
    let bad = |m: String| EditError::Input(path.into(), m);
    let f = std::fs::File::open(path).map_err(|e| data::error::DataError::io(path, e))?;
    let mut z = zip::ZipArchive::new(f).map_err(|e| bad(format!("not an npz: {e}")))?;
    let mut e = z.by_name("arr_0.npy").map_err(|e| bad(format!("no arr_0.npy: {e}")))?;
    let mut buf = vec![];
    e.read_to_end(&mut buf).map_err(|e| data::error::DataError::io(path, e))?;
    if buf.len() < 10 || &buf[..6] != b"\x93NUMPY" {
        return Err(bad("arr_0.npy: not an npy file".into()));
    }
    let hl = u16::from_le_bytes([buf[8], buf[9]]) as usize;
    let head = std::str::from_utf8(&buf[10..10 + hl]).map_err(|_| bad("npy header".into()))?;
    let descr = head.split("'descr': '").nth(1).and_then(|s| s.split('\'').next()).ok_or_else(|| bad("npy descr".into()))?.to_string();
    let shape_s = head.split("'shape': (").nth(1).and_then(|s| s.split(')').next()).ok_or_else(|| bad("npy shape".into()))?;
    let shape: Vec<usize> = shape_s.split(',').map(str::trim).filter(|s| !s.is_empty()).map(|s| s.parse().map_err(|_| bad(format!("npy shape `{shape_s}`")))).collect::<Result<_>>()?;
    Ok((descr, shape, buf[10 + hl..].to_vec()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_and_header_alignment() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("d.npz");
        let mut w = NpzWriter::create(&p, "<u2", &[2, 3]).unwrap();
        w.write_u16(&[1, 2, 3]).unwrap();
        assert!(!p.exists(), "written under a temporary name until finished");
        w.write_u16(&[4, 5, 65535]).unwrap();
        assert!(w.write_u16(&[9]).is_err());
        w.finish().unwrap();
        let (d, s, b) = read(&p).unwrap();
        assert_eq!((d.as_str(), s), ("<u2", vec![2, 3]));
        let v: Vec<u16> = b.chunks(2).map(|c| u16::from_le_bytes([c[0], c[1]])).collect();
        assert_eq!(v, vec![1, 2, 3, 4, 5, 65535]);
        assert_eq!(header("|u1", &[7]).len() % 64, 0);
        let short = NpzWriter::create(&dir.path().join("s.npz"), "|u1", &[4]).unwrap();
        assert!(short.finish().is_err());
    }
}
