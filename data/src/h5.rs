//! Thin layer over `hdf5-pure` (no system HDF5): write a flat list of `path → array` as nested
//! groups, read arrays back with shape checks and errors that name the file and dataset.

use crate::error::{DataError, Result};
use hdf5_pure::{AttrValue, DType, FileBuilder, GroupBuilder, make_f32_type};
use std::collections::BTreeMap;
use std::path::Path;

/// A dense row-major array with its shape.
#[derive(Clone, Debug, PartialEq)]
pub struct Array<T> {
    pub shape: Vec<usize>,
    pub data: Vec<T>,
}

impl<T: Clone> Array<T> {
    pub fn new(shape: Vec<usize>, data: Vec<T>) -> Self {
        debug_assert_eq!(shape.iter().product::<usize>(), data.len(), "shape/data mismatch");
        Array { shape, data }
    }
    pub fn rows(&self) -> usize {
        self.shape.first().copied().unwrap_or(0)
    }
    pub fn row_len(&self) -> usize {
        self.shape.iter().skip(1).product()
    }
    pub fn row(&self, i: usize) -> &[T] {
        let r = self.row_len();
        &self.data[i * r..(i + 1) * r]
    }
    pub fn is_empty(&self) -> bool {
        self.data.is_empty()
    }
}

/// One dataset to write.
#[derive(Clone, Debug)]
pub enum H5Value {
    F64(Array<f64>),
    F32(Array<f32>),
    I64(Array<i64>),
    /// An empty float32 dataset of shape (0,): how the release marks a missing signal.
    EmptyF32,
}

/// Datasets keyed by their full path (`state/joint/position`), plus group attributes keyed by
/// group path (`state/joint` → `name` → strings).
#[derive(Default)]
pub struct H5Tree {
    pub datasets: BTreeMap<String, H5Value>,
    pub group_string_attrs: BTreeMap<String, Vec<(String, Vec<String>)>>,
}

#[derive(Default)]
struct Node {
    datasets: Vec<(String, H5Value)>,
    groups: BTreeMap<String, Node>,
    attrs: Vec<(String, Vec<String>)>,
}

trait Sink {
    fn dataset(&mut self, name: &str) -> &mut hdf5_pure::DatasetBuilder;
    fn group(&mut self, name: &str) -> GroupBuilder;
    fn add(&mut self, g: hdf5_pure::FinishedGroup);
}
impl Sink for FileBuilder {
    fn dataset(&mut self, name: &str) -> &mut hdf5_pure::DatasetBuilder {
        self.create_dataset(name)
    }
    fn group(&mut self, name: &str) -> GroupBuilder {
        self.create_group(name)
    }
    fn add(&mut self, g: hdf5_pure::FinishedGroup) {
        self.add_group(g)
    }
}
impl Sink for GroupBuilder {
    fn dataset(&mut self, name: &str) -> &mut hdf5_pure::DatasetBuilder {
        self.create_dataset(name)
    }
    fn group(&mut self, name: &str) -> GroupBuilder {
        self.create_group(name)
    }
    fn add(&mut self, g: hdf5_pure::FinishedGroup) {
        self.add_group(g)
    }
}

fn shape64(s: &[usize]) -> Vec<u64> {
    s.iter().map(|&x| x as u64).collect()
}

fn emit<S: Sink>(sink: &mut S, node: Node) {
    for (name, v) in node.datasets {
        let d = sink.dataset(&name);
        match v {
            H5Value::F64(a) => {
                d.with_f64_data(&a.data).with_shape(&shape64(&a.shape));
            }
            H5Value::F32(a) => {
                d.with_f32_data(&a.data).with_shape(&shape64(&a.shape));
            }
            H5Value::I64(a) => {
                d.with_i64_data(&a.data).with_shape(&shape64(&a.shape));
            }
            H5Value::EmptyF32 => {
                d.with_dtype(make_f32_type()).with_shape(&[0]);
            }
        }
    }
    for (name, child) in node.groups {
        let mut g = sink.group(&name);
        for (k, vals) in &child.attrs {
            g.set_attr(k, AttrValue::AsciiStringArray(vals.clone()));
        }
        let attrs_done = Node { attrs: vec![], ..child };
        emit(&mut g, attrs_done);
        sink.add(g.finish());
    }
}

impl H5Tree {
    pub fn insert(&mut self, path: &str, v: H5Value) {
        self.datasets.insert(path.to_string(), v);
    }
    /// Serialize to `path` atomically.
    pub fn write(self, path: &Path) -> Result<()> {
        let mut root = Node::default();
        for (full, v) in self.datasets {
            let parts: Vec<&str> = full.split('/').collect();
            let mut node = &mut root;
            for g in &parts[..parts.len() - 1] {
                node = node.groups.entry(g.to_string()).or_default();
            }
            node.datasets.push((parts[parts.len() - 1].to_string(), v));
        }
        for (gpath, attrs) in self.group_string_attrs {
            let mut node = &mut root;
            for g in gpath.split('/') {
                node = node.groups.entry(g.to_string()).or_default();
            }
            node.attrs.extend(attrs);
        }
        let mut fb = FileBuilder::new();
        emit(&mut fb, root);
        crate::atomic::write_with(path, |tmp| fb.write(tmp).map_err(|e| DataError::hdf5(path, "/", e)))
    }
}

/// An opened HDF5 file whose errors name the file.
pub struct H5File {
    pub path: std::path::PathBuf,
    file: hdf5_pure::File,
}

impl H5File {
    pub fn open(path: &Path) -> Result<H5File> {
        if !path.exists() {
            return Err(DataError::io(path, std::io::Error::new(std::io::ErrorKind::NotFound, "no such file")));
        }
        let file = hdf5_pure::File::open(path)
            .map_err(|e| DataError::hdf5(path, "/", format!("cannot open (truncated or not HDF5?): {e}")))?;
        Ok(H5File { path: path.to_path_buf(), file })
    }

    pub fn has(&self, name: &str) -> bool {
        self.file.dataset(name).is_ok()
    }

    fn ds(&self, name: &str) -> Result<hdf5_pure::Dataset> {
        self.file.dataset(name).map_err(|_| DataError::missing(&self.path, name))
    }

    pub fn shape(&self, name: &str) -> Result<Vec<usize>> {
        let d = self.ds(name)?;
        let s = d.shape().map_err(|e| DataError::hdf5(&self.path, name, e))?;
        Ok(s.into_iter().map(|x| x as usize).collect())
    }

    /// Read any numeric dataset as f64 (the release stores f64; empty f32 (0,) arrays read as empty).
    pub fn f64(&self, name: &str) -> Result<Array<f64>> {
        let d = self.ds(name)?;
        let shape: Vec<usize> =
            d.shape().map_err(|e| DataError::hdf5(&self.path, name, e))?.into_iter().map(|x| x as usize).collect();
        match d.dtype().map_err(|e| DataError::hdf5(&self.path, name, e))? {
            DType::F32
            | DType::F64
            | DType::I8
            | DType::I16
            | DType::I32
            | DType::I64
            | DType::U8
            | DType::U16
            | DType::U32
            | DType::U64 => {}
            other => {
                return Err(DataError::hdf5(&self.path, name, format!("expected a numeric dataset, found {other}")));
            }
        }
        let data = if shape.iter().product::<usize>() == 0 {
            vec![]
        } else {
            d.read_f64().map_err(|e| DataError::hdf5(&self.path, name, e))?
        };
        if data.len() != shape.iter().product::<usize>() {
            return Err(DataError::hdf5(
                &self.path,
                name,
                format!("read {} values for shape {shape:?} (truncated file?)", data.len()),
            ));
        }
        Ok(Array { shape, data })
    }

    pub fn i64(&self, name: &str) -> Result<Array<i64>> {
        let d = self.ds(name)?;
        let shape: Vec<usize> =
            d.shape().map_err(|e| DataError::hdf5(&self.path, name, e))?.into_iter().map(|x| x as usize).collect();
        let data = if shape.iter().product::<usize>() == 0 {
            vec![]
        } else {
            d.read_i64().map_err(|e| DataError::hdf5(&self.path, name, e))?
        };
        if data.len() != shape.iter().product::<usize>() {
            return Err(DataError::hdf5(
                &self.path,
                name,
                format!("read {} values for shape {shape:?} (truncated file?)", data.len()),
            ));
        }
        Ok(Array { shape, data })
    }

    /// A string-array attribute of a group (DigitalWorld joint names).
    pub fn group_strings(&self, group: &str, attr: &str) -> Result<Vec<String>> {
        let g = self.file.group(group).map_err(|_| DataError::missing(&self.path, group))?;
        let attrs = g.attrs().map_err(|e| DataError::hdf5(&self.path, group, e))?;
        match attrs.get(attr) {
            Some(AttrValue::AsciiStringArray(v))
            | Some(AttrValue::StringArray(v))
            | Some(AttrValue::VarLenStringArray(v))
            | Some(AttrValue::VarLenAsciiStringArray(v)) => Ok(v.clone()),
            Some(other) => Err(DataError::hdf5(
                &self.path,
                format!("{group}@{attr}"),
                format!("expected strings, found {other:?}"),
            )),
            None => Err(DataError::missing(&self.path, format!("{group}@{attr}"))),
        }
    }

    /// Read `name` as f64 and require `shape` (use `None` for "any" in a dimension).
    pub fn f64_shaped(&self, name: &str, shape: &[Option<usize>]) -> Result<Array<f64>> {
        let a = self.f64(name)?;
        let ok = a.shape.len() == shape.len() && a.shape.iter().zip(shape).all(|(g, w)| w.is_none_or(|w| w == *g));
        if !ok {
            let expected = format!(
                "({})",
                shape.iter().map(|d| d.map_or("N".to_string(), |x| x.to_string())).collect::<Vec<_>>().join(",")
            );
            return Err(DataError::Shape { path: self.path.clone(), field: name.into(), expected, got: a.shape });
        }
        crate::error::check_finite(&self.path, name, &a.data)?;
        Ok(a)
    }
}
