//! NumPy `.npz` (a zip of `.npy` files, deflated as `np.savez_compressed` writes or stored as
//! `np.savez` does) with one array `arr_0`, written as a stream so that long episodes never sit
//! in memory whole; and a reader (both storages).

use crate::{EditError, Result};
use std::io::{Read, Write};
use std::path::{Path, PathBuf};

pub use data::npy::header;

/// How the `.npy` inside the zip is stored.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum NpzStorage {
    /// Deflate at level 1 (what `np.savez_compressed` writes; `np.load` reads it unchanged).
    /// Deviation: the release writes `np.savez` (stored); smooth depth maps deflate ~4–8×.
    #[default]
    Deflate,
    /// Uncompressed, the released byte layout.
    Stored,
}

type Zip = zip::ZipWriter<std::io::BufWriter<std::fs::File>>;

/// Streams the elements of `arr_0` (C order) into a temporary file, renamed on `finish`. The
/// compression and the writing run on a thread of their own, off the caller's critical path.
pub struct NpzWriter {
    path: PathBuf,
    tmp: PathBuf,
    tx: Option<std::sync::mpsc::SyncSender<Vec<u8>>>,
    worker: Option<std::thread::JoinHandle<Result<()>>>,
    remaining: usize,
    elem: usize,
    finished: bool,
}

impl NpzWriter {
    /// `descr` is `<u2` (uint16) or `|u1` (uint8).
    pub fn create(path: &Path, descr: &str, shape: &[usize], storage: NpzStorage) -> Result<NpzWriter> {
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
        let opt = zip::write::SimpleFileOptions::default().large_file(n * elem > (1 << 31));
        let opt = match storage {
            NpzStorage::Stored => opt.compression_method(zip::CompressionMethod::Stored),
            NpzStorage::Deflate => opt.compression_method(zip::CompressionMethod::Deflated).compression_level(Some(1)),
        };
        let ze = |e: zip::result::ZipError| EditError::Input(path.into(), format!("zip: {e}"));
        zip.start_file("arr_0.npy", opt).map_err(ze)?;
        zip.write_all(&header(descr, shape)).map_err(|e| data::error::DataError::io(path, e))?;
        let (tx, rx) = std::sync::mpsc::sync_channel::<Vec<u8>>(8);
        let p = path.to_path_buf();
        let worker = std::thread::Builder::new()
            .name("npz-writer".into())
            .spawn(move || write_all(zip, rx, &p))
            .map_err(|e| data::error::DataError::io(path, e))?;
        Ok(NpzWriter {
            path: path.into(),
            tmp,
            tx: Some(tx),
            worker: Some(worker),
            remaining: n,
            elem,
            finished: false,
        })
    }
    pub fn write_u16(&mut self, v: &[u16]) -> Result<()> {
        let b: Vec<u8> = v.iter().flat_map(|x| x.to_le_bytes()).collect();
        self.send(b, v.len())
    }
    pub fn write_u8(&mut self, v: &[u8]) -> Result<()> {
        self.send(v.to_vec(), v.len())
    }
    fn send(&mut self, b: Vec<u8>, n: usize) -> Result<()> {
        if n > self.remaining || b.len() != n * self.elem {
            return Err(EditError::Failed(format!("{}: more elements than the declared shape", self.path.display())));
        }
        self.remaining -= n;
        let sent = self.tx.as_ref().map(|tx| tx.send(b).is_ok()).unwrap_or(false);
        if sent {
            Ok(())
        } else {
            Err(self
                .join()
                .err()
                .unwrap_or_else(|| EditError::Failed(format!("{}: writer stopped", self.path.display()))))
        }
    }
    /// Closes the stream and waits for the writer thread; its error, if any.
    fn join(&mut self) -> Result<()> {
        self.tx = None;
        match self.worker.take().map(|h| h.join()) {
            Some(Ok(r)) => r,
            Some(Err(_)) => Err(EditError::Failed(format!("{}: writer thread panicked", self.path.display()))),
            None => Ok(()),
        }
    }
    pub fn finish(mut self) -> Result<()> {
        if self.remaining != 0 {
            return Err(EditError::Failed(format!("{}: {} elements missing", self.path.display(), self.remaining)));
        }
        self.join()?;
        std::fs::rename(&self.tmp, &self.path).map_err(|e| data::error::DataError::io(&self.path, e))?;
        self.finished = true;
        Ok(())
    }
}

impl Drop for NpzWriter {
    /// An unfinished (or failed) writer leaves no temporary file behind.
    fn drop(&mut self) {
        if !self.finished {
            let _ = self.join();
            let _ = std::fs::remove_file(&self.tmp);
        }
    }
}

/// The writer thread: every chunk into the zip, then the central directory and an fsync.
fn write_all(mut zip: Zip, rx: std::sync::mpsc::Receiver<Vec<u8>>, path: &Path) -> Result<()> {
    let io = |e| EditError::from(data::error::DataError::io(path, e));
    for b in rx {
        zip.write_all(&b).map_err(io)?;
    }
    let w = zip.finish().map_err(|e| EditError::Input(path.into(), format!("zip: {e}")))?;
    w.into_inner().map_err(|e| io(e.into_error()))?.sync_all().map_err(io)
}

/// Read `arr_0` of an npz: (descr, shape, raw little-endian bytes).
pub fn read(path: &Path) -> Result<(String, Vec<usize>, Vec<u8>)> {
    let bad = |m: String| EditError::Input(path.into(), m);
    let f = std::fs::File::open(path).map_err(|e| data::error::DataError::io(path, e))?;
    let mut z = zip::ZipArchive::new(f).map_err(|e| bad(format!("not an npz: {e}")))?;
    let mut e = z.by_name("arr_0.npy").map_err(|e| bad(format!("no arr_0.npy: {e}")))?;
    let mut buf = vec![];
    e.read_to_end(&mut buf).map_err(|e| data::error::DataError::io(path, e))?;
    let a = data::npy::decode(&buf, &path.join("arr_0.npy"))?;
    Ok((a.descr, a.shape, a.data))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_and_header_alignment() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("d.npz");
        let mut w = NpzWriter::create(&p, "<u2", &[2, 3], NpzStorage::Deflate).unwrap();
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
        let short = NpzWriter::create(&dir.path().join("s.npz"), "|u1", &[4], NpzStorage::Stored).unwrap();
        assert!(short.finish().is_err());
    }
}
