//! `depthmap.npz` / `depthmap_canny.npz` as the authors' readers see them: NumPy's `np.load`
//! reads our deflated (default) and stored files, with every value equal to what was written and
//! the zip entry stored the way it was asked for.

use edit::npz::{NpzStorage, NpzWriter};
use r2e2r_tests::run_py;
use std::path::Path;

/// NumPy's view of `arr_0`: (zip compress_type, dtype, shape), the raw values dumped to `dump`.
fn numpy_load(path: &Path, dump: &Path) -> (u32, String, Vec<usize>) {
    let out = run_py(&format!(
        "import numpy as np, zipfile\nz = zipfile.ZipFile({p:?})\nprint(z.getinfo('arr_0.npy').compress_type)\na = np.load({p:?})['arr_0']\nprint(a.dtype.str)\nprint(','.join(map(str, a.shape)))\na.tofile({d:?})",
        p = path.to_str().unwrap(),
        d = dump.to_str().unwrap()
    ));
    let l: Vec<&str> = out.lines().collect();
    (l[0].parse().unwrap(), l[1].into(), l[2].split(',').map(|v| v.parse().unwrap()).collect())
}

#[test]
fn numpy_reads_every_value_of_deflated_and_stored_npz() {
    let dir = tempfile::tempdir().unwrap();
    let shape = [5usize, 3, 24, 32];
    let n: usize = shape.iter().product();
    // Depth-like: smooth ramps in mm, a few holes (0) and the clamp value 65535.
    let depth: Vec<u16> = (0..n)
        .map(|i| {
            if i % 97 == 0 {
                0
            } else if i % 101 == 0 {
                65535
            } else {
                400 + (i % 768) as u16 * 3
            }
        })
        .collect();
    let edges: Vec<u8> = (0..n).map(|i| if (i * 7) % 13 == 0 { 255 } else { 0 }).collect();
    let mut sizes = vec![];
    for (storage, method) in [(NpzStorage::Deflate, 8u32), (NpzStorage::Stored, 0)] {
        let p = dir.path().join(format!("depth_{method}.npz"));
        let mut w = NpzWriter::create(&p, "<u2", &shape, storage).unwrap();
        for chunk in depth.chunks(n / 3 + 1) {
            w.write_u16(chunk).unwrap();
        }
        w.finish().unwrap();
        let dump = dir.path().join("dump.bin");
        let (m, dtype, s) = numpy_load(&p, &dump);
        assert_eq!((m, dtype.as_str(), s.as_slice()), (method, "<u2", &shape[..]));
        let got: Vec<u16> = std::fs::read(&dump).unwrap().chunks(2).map(|c| u16::from_le_bytes([c[0], c[1]])).collect();
        assert_eq!(got.len(), n);
        assert!(got == depth, "NumPy reads other values than were written ({storage:?})");
        sizes.push(std::fs::metadata(&p).unwrap().len());

        let p = dir.path().join(format!("canny_{method}.npz"));
        let mut w = NpzWriter::create(&p, "|u1", &shape, storage).unwrap();
        w.write_u8(&edges).unwrap();
        w.finish().unwrap();
        let (m, dtype, s) = numpy_load(&p, &dump);
        assert_eq!((m, dtype.as_str(), s.as_slice()), (method, "|u1", &shape[..]));
        assert!(std::fs::read(&dump).unwrap() == edges, "NumPy reads other edge values ({storage:?})");
    }
    assert!(sizes[0] * 3 < sizes[1], "deflated {} B is not much smaller than stored {} B", sizes[0], sizes[1]);
}

#[test]
fn an_unfinished_npz_leaves_no_file() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("d.npz");
    let mut w = NpzWriter::create(&p, "<u2", &[4, 4], NpzStorage::Deflate).unwrap();
    w.write_u16(&[1; 8]).unwrap();
    drop(w);
    let left: Vec<_> = std::fs::read_dir(dir.path()).unwrap().flatten().map(|e| e.file_name()).collect();
    assert!(left.is_empty(), "left behind: {left:?}");
}
