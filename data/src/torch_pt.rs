//! Minimal PyTorch `.pt` support for the sim frame folders (`{view}_intrinsic.pt`,
//! `{view}_extrinsic.pt`): one dense float tensor per file, in torch's zip container
//! (`<name>/data.pkl`, `<name>/data/0`, `<name>/version`, `<name>/byteorder`) with a protocol-2
//! pickle that rebuilds it through `torch._utils._rebuild_tensor_v2`. The reader runs a small
//! pickle machine that covers what `torch.save(tensor)` emits for float32/float64 tensors.

use crate::error::{DataError, Result};
use std::io::{Read, Write};
use std::path::Path;

#[derive(Clone, Debug, PartialEq)]
pub struct PtTensor {
    pub shape: Vec<usize>,
    pub data: Vec<f64>,
}

fn unicode(out: &mut Vec<u8>, s: &str) {
    out.push(b'X');
    out.extend((s.len() as u32).to_le_bytes());
    out.extend(s.as_bytes());
}
fn int(out: &mut Vec<u8>, v: usize) {
    if v < 256 {
        out.extend([b'K', v as u8]);
    } else {
        out.push(b'J');
        out.extend((v as i32).to_le_bytes());
    }
}
fn tuple(out: &mut Vec<u8>, vals: &[usize]) {
    out.push(b'(');
    for v in vals {
        int(out, *v);
    }
    out.push(b't');
}

/// Pickle ops that rebuild one tensor stored under storage `key`.
fn tensor_ops(p: &mut Vec<u8>, t: &PtTensor, key: &str) {
    p.extend(b"ctorch._utils\n_rebuild_tensor_v2\n(");
    p.push(b'(');
    unicode(p, "storage");
    p.extend(b"ctorch\nFloatStorage\n");
    unicode(p, key);
    unicode(p, "cpu");
    int(p, t.data.len());
    p.extend(b"tQ");
    int(p, 0);
    tuple(p, &t.shape);
    let mut stride = vec![1usize; t.shape.len()];
    for i in (0..t.shape.len().saturating_sub(1)).rev() {
        stride[i] = stride[i + 1] * t.shape[i + 1];
    }
    tuple(p, &stride);
    p.push(0x89); // NEWFALSE: requires_grad
    p.extend(b"ccollections\nOrderedDict\n)RtR");
}

fn check(path: &Path, name: &str, t: &PtTensor) -> Result<()> {
    if t.shape.iter().product::<usize>() != t.data.len() {
        return Err(DataError::invalid(
            path,
            format!("tensor `{name}`: shape {:?} does not match {} values", t.shape, t.data.len()),
        ));
    }
    crate::error::check_finite(path, name, &t.data)
}

fn write_zip(path: &Path, pickle: &[u8], storages: &[Vec<u8>]) -> Result<()> {
    let stem = path.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_else(|| "archive".into());
    crate::atomic::write_with(path, |tmp| {
        let f = std::fs::File::create(tmp).map_err(|e| DataError::io(tmp, e))?;
        let mut z = zip::ZipWriter::new(f);
        let opt = zip::write::SimpleFileOptions::default().compression_method(zip::CompressionMethod::Stored);
        let ze = |e: zip::result::ZipError| DataError::invalid(path, format!("zip: {e}"));
        let mut files: Vec<(String, &[u8])> = vec![("data.pkl".into(), pickle), ("byteorder".into(), b"little")];
        for (k, s) in storages.iter().enumerate() {
            files.push((format!("data/{k}"), s));
        }
        files.push(("version".into(), b"3\n"));
        for (name, data) in files {
            z.start_file(format!("{stem}/{name}"), opt).map_err(ze)?;
            z.write_all(data).map_err(|e| DataError::io(path, e))?;
        }
        z.finish().map_err(ze)?;
        Ok(())
    })
}

/// Write a float32 tensor as torch does (`torch.save(t, path)`), atomically.
pub fn write_pt(path: &Path, t: &PtTensor) -> Result<()> {
    check(path, "tensor", t)?;
    let mut p = vec![0x80, 2];
    tensor_ops(&mut p, t, "0");
    p.push(b'.');
    write_zip(path, &p, &[t.data.iter().flat_map(|v| (*v as f32).to_le_bytes()).collect()])
}

/// Write a state dict (`torch.save(OrderedDict(entries))`), or `{wrap: state_dict}` as training
/// checkpoints hold it (e.g. `model_state_dict`), float32, atomically.
pub fn write_state_dict(path: &Path, entries: &[(String, PtTensor)], wrap: Option<&str>) -> Result<()> {
    let mut p = vec![0x80, 2];
    if let Some(k) = wrap {
        p.push(b'}');
        unicode(&mut p, k);
    }
    p.extend(b"ccollections\nOrderedDict\n)R(");
    let mut storages = vec![];
    for (k, (name, t)) in entries.iter().enumerate() {
        check(path, name, t)?;
        unicode(&mut p, name);
        tensor_ops(&mut p, t, &k.to_string());
        storages.push(t.data.iter().flat_map(|v| (*v as f32).to_le_bytes()).collect());
    }
    p.push(b'u');
    if wrap.is_some() {
        p.push(b's');
    }
    p.push(b'.');
    write_zip(path, &p, &storages)
}

#[derive(Clone, Debug, PartialEq)]
enum P {
    Mark,
    None,
    Bool(bool),
    Int(i64),
    Float(f64),
    Str(String),
    Tuple(Vec<P>),
    Global(String),
    PersId(Box<P>),
    Reduce(Box<P>, Box<P>),
    Dict,
}

fn run_pickle(b: &[u8], path: &Path) -> Result<P> {
    let bad = |m: &str| DataError::invalid(path, format!("unsupported or corrupt pickle in data.pkl: {m}"));
    let mut st: Vec<P> = vec![];
    let mut memo: std::collections::HashMap<u32, P> = Default::default();
    let mut i = 0;
    let take = |i: &mut usize, n: usize| -> Result<&[u8]> {
        let s = b.get(*i..*i + n).ok_or_else(|| bad("truncated"))?;
        *i += n;
        Ok(s)
    };
    let line = |i: &mut usize| -> Result<String> {
        let end = b[*i..].iter().position(|c| *c == b'\n').ok_or_else(|| bad("unterminated GLOBAL"))?;
        let s = String::from_utf8_lossy(&b[*i..*i + end]).into_owned();
        *i += end + 1;
        Ok(s)
    };
    let pop_mark = |st: &mut Vec<P>| -> Result<Vec<P>> {
        let m = st.iter().rposition(|p| *p == P::Mark).ok_or_else(|| bad("no MARK"))?;
        let items = st.split_off(m + 1);
        st.pop();
        Ok(items)
    };
    loop {
        let op = *b.get(i).ok_or_else(|| bad("no STOP"))?;
        i += 1;
        match op {
            0x80 => {
                take(&mut i, 1)?;
            }
            0x95 => {
                take(&mut i, 8)?;
            }
            b'c' => {
                let m = line(&mut i)?;
                let n = line(&mut i)?;
                st.push(P::Global(format!("{m}.{n}")));
            }
            0x93 => {
                let n = st.pop();
                let m = st.pop();
                match (m, n) {
                    (Some(P::Str(m)), Some(P::Str(n))) => st.push(P::Global(format!("{m}.{n}"))),
                    _ => return Err(bad("STACK_GLOBAL")),
                }
            }
            b'(' => st.push(P::Mark),
            b't' => {
                let items = pop_mark(&mut st)?;
                st.push(P::Tuple(items));
            }
            b')' => st.push(P::Tuple(vec![])),
            0x85..=0x87 => {
                let k = (op - 0x84) as usize;
                if st.len() < k {
                    return Err(bad("TUPLEn"));
                }
                let items = st.split_off(st.len() - k);
                st.push(P::Tuple(items));
            }
            b'X' => {
                let n = u32::from_le_bytes(take(&mut i, 4)?.try_into().expect("take returned 4 bytes")) as usize;
                st.push(P::Str(String::from_utf8_lossy(take(&mut i, n)?).into_owned()));
            }
            0x8c => {
                let n = take(&mut i, 1)?[0] as usize;
                st.push(P::Str(String::from_utf8_lossy(take(&mut i, n)?).into_owned()));
            }
            b'K' => {
                let v = take(&mut i, 1)?[0];
                st.push(P::Int(v as i64));
            }
            b'M' => {
                let v = u16::from_le_bytes(take(&mut i, 2)?.try_into().expect("take returned 2 bytes"));
                st.push(P::Int(v as i64));
            }
            b'J' => {
                let v = i32::from_le_bytes(take(&mut i, 4)?.try_into().expect("take returned 4 bytes"));
                st.push(P::Int(v as i64));
            }
            0x8a => {
                let n = take(&mut i, 1)?[0] as usize;
                let s = take(&mut i, n)?;
                let mut v: i64 = 0;
                for (k, byte) in s.iter().enumerate().take(8) {
                    v |= (*byte as i64) << (8 * k);
                }
                st.push(P::Int(v));
            }
            b'G' => {
                let v = f64::from_be_bytes(take(&mut i, 8)?.try_into().expect("take returned 8 bytes"));
                st.push(P::Float(v));
            }
            0x88 => st.push(P::Bool(true)),
            0x89 => st.push(P::Bool(false)),
            b'N' => st.push(P::None),
            b'}' => st.push(P::Dict),
            b'u' => {
                pop_mark(&mut st)?;
            }
            b's' => {
                st.pop();
                st.pop();
            }
            b'b' => {
                st.pop();
            }
            b'q' => {
                let k = take(&mut i, 1)?[0] as u32;
                memo.insert(k, st.last().cloned().ok_or_else(|| bad("BINPUT"))?);
            }
            b'r' => {
                let k = u32::from_le_bytes(take(&mut i, 4)?.try_into().expect("take returned 4 bytes"));
                memo.insert(k, st.last().cloned().ok_or_else(|| bad("LONG_BINPUT"))?);
            }
            0x94 => {
                let k = memo.len() as u32;
                memo.insert(k, st.last().cloned().ok_or_else(|| bad("MEMOIZE"))?);
            }
            b'h' => {
                let k = take(&mut i, 1)?[0] as u32;
                st.push(memo.get(&k).cloned().ok_or_else(|| bad("BINGET"))?);
            }
            b'j' => {
                let k = u32::from_le_bytes(take(&mut i, 4)?.try_into().expect("take returned 4 bytes"));
                st.push(memo.get(&k).cloned().ok_or_else(|| bad("LONG_BINGET"))?);
            }
            b'Q' => {
                let p = st.pop().ok_or_else(|| bad("BINPERSID"))?;
                st.push(P::PersId(Box::new(p)));
            }
            b'R' => {
                let args = st.pop().ok_or_else(|| bad("REDUCE"))?;
                let f = st.pop().ok_or_else(|| bad("REDUCE"))?;
                st.push(P::Reduce(Box::new(f), Box::new(args)));
            }
            b'.' => return st.pop().ok_or_else(|| bad("empty stack at STOP")),
            o => return Err(bad(&format!("opcode 0x{o:02x}"))),
        }
    }
}

/// Read a dense float tensor saved with `torch.save` (or `write_pt`).
pub fn read_pt(path: &Path) -> Result<PtTensor> {
    let f = std::fs::File::open(path).map_err(|e| DataError::io(path, e))?;
    let mut z = zip::ZipArchive::new(f).map_err(|e| DataError::invalid(path, format!("not a torch zip file: {e}")))?;
    let names: Vec<String> = z.file_names().map(String::from).collect();
    let pkl =
        names.iter().find(|n| n.ends_with("/data.pkl")).cloned().ok_or_else(|| DataError::missing(path, "data.pkl"))?;
    let prefix = pkl.trim_end_matches("data.pkl").to_string();
    let mut pb = vec![];
    z.by_name(&pkl)
        .map_err(|e| DataError::invalid(path, e.to_string()))?
        .read_to_end(&mut pb)
        .map_err(|e| DataError::io(path, e))?;
    let bad = |m: &str| DataError::invalid(path, format!("data.pkl does not hold a single tensor: {m}"));
    let P::Reduce(f, args) = run_pickle(&pb, path)? else { return Err(bad("top object is not a rebuild call")) };
    if *f != P::Global("torch._utils._rebuild_tensor_v2".into()) {
        return Err(bad("not _rebuild_tensor_v2"));
    }
    let P::Tuple(a) = *args else { return Err(bad("arguments")) };
    let (Some(P::PersId(pid)), Some(P::Int(offset)), Some(P::Tuple(shape)), Some(P::Tuple(stride))) =
        (a.first(), a.get(1), a.get(2), a.get(3))
    else {
        return Err(bad("arguments"));
    };
    let P::Tuple(pid) = &**pid else { return Err(bad("storage id")) };
    let (Some(P::Global(kind)), Some(P::Str(key))) = (pid.get(1), pid.get(2)) else { return Err(bad("storage id")) };
    let ints = |v: &[P]| -> Result<Vec<usize>> {
        v.iter().map(|p| if let P::Int(x) = p { Ok(*x as usize) } else { Err(bad("shape")) }).collect()
    };
    let (shape, stride) = (ints(shape)?, ints(stride)?);
    let mut raw = vec![];
    z.by_name(&format!("{prefix}data/{key}"))
        .map_err(|_| DataError::missing(path, format!("{prefix}data/{key}")))?
        .read_to_end(&mut raw)
        .map_err(|e| DataError::io(path, e))?;
    let (width, read): (usize, fn(&[u8]) -> f64) = match kind.as_str() {
        "torch.FloatStorage" => (4, |c| f32::from_le_bytes(c.try_into().expect("take returned 4 bytes")) as f64),
        "torch.DoubleStorage" => (8, |c| f64::from_le_bytes(c.try_into().expect("take returned 8 bytes"))),
        o => return Err(bad(&format!("storage {o} (float32/float64 only)"))),
    };
    let storage: Vec<f64> = raw.chunks_exact(width).map(read).collect();
    let n: usize = shape.iter().product();
    let mut data = Vec::with_capacity(n);
    for lin in 0..n {
        let (mut rem, mut off) = (lin, *offset as usize);
        for d in (0..shape.len()).rev() {
            off += (rem % shape[d]) * stride[d];
            rem /= shape[d];
        }
        data.push(*storage.get(off).ok_or_else(|| bad("storage shorter than the tensor"))?);
    }
    Ok(PtTensor { shape, data })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pt_round_trip_and_corruption_is_named() {
        let d = tempfile::tempdir().unwrap();
        let p = d.path().join("head_extrinsic.pt");
        let t = PtTensor { shape: vec![2, 4, 4], data: (0..32).map(|i| i as f64 * 0.25 - 3.0).collect() };
        write_pt(&p, &t).unwrap();
        assert_eq!(read_pt(&p).unwrap(), t);
        let bytes = std::fs::read(&p).unwrap();
        std::fs::write(&p, &bytes[..bytes.len() / 2]).unwrap();
        let e = read_pt(&p).unwrap_err().to_string();
        assert!(e.contains("head_extrinsic.pt"), "{e}");
    }
}
