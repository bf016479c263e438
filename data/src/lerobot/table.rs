//! Parquet files as pyarrow writes them for LeRobot: Snappy pages, vectors as
//! `fixed_size_list<element: float>[n]`, lists as `list<element: …>`, strings as (large) UTF-8,
//! the Hugging Face / pandas schema metadata where LeRobot's readers use it. Written under a
//! temporary name and renamed.

use crate::error::{DataError, Result};
use arrow_array::builder::{ListBuilder, StringBuilder};
use arrow_array::{
    ArrayRef, FixedSizeListArray, Float32Array, Float64Array, Int64Array, LargeStringArray, ListArray, RecordBatch,
};
use arrow_schema::{DataType, Field, Schema};
use std::collections::HashMap;
use std::path::Path;
use std::sync::Arc;

/// A column under construction: its name and array.
pub struct Column(pub String, pub ArrayRef);

fn element(dt: DataType) -> Arc<Field> {
    Arc::new(Field::new("element", dt, true))
}

pub fn i64s(name: &str, v: Vec<i64>) -> Column {
    Column(name.into(), Arc::new(Int64Array::from(v)))
}
pub fn f32s(name: &str, v: Vec<f32>) -> Column {
    Column(name.into(), Arc::new(Float32Array::from(v)))
}
pub fn f64s(name: &str, v: Vec<f64>) -> Column {
    Column(name.into(), Arc::new(Float64Array::from(v)))
}
pub fn large_strings(name: &str, v: Vec<String>) -> Column {
    Column(name.into(), Arc::new(LargeStringArray::from(v)))
}

/// Rows of `dim` float32 values as `fixed_size_list<element: float>[dim]`.
pub fn f32_vectors(name: &str, rows: &[Vec<f32>], dim: usize) -> Result<Column> {
    let flat: Vec<f32> = rows.iter().flat_map(|r| r.iter().copied()).collect();
    if flat.len() != rows.len() * dim {
        return Err(DataError::invalid(Path::new(name), format!("every row of `{name}` must hold {dim} values")));
    }
    let a =
        FixedSizeListArray::try_new(element(DataType::Float32), dim as i32, Arc::new(Float32Array::from(flat)), None)
            .map_err(|e| DataError::invalid(Path::new(name), e.to_string()))?;
    Ok(Column(name.into(), Arc::new(a)))
}

/// One `list<element: double>` per row.
pub fn f64_lists(name: &str, rows: Vec<Vec<f64>>) -> Column {
    let a = ListArray::from_iter_primitive::<arrow_array::types::Float64Type, _, _>(
        rows.into_iter().map(|r| Some(r.into_iter().map(Some).collect::<Vec<_>>())),
    );
    Column(name.into(), Arc::new(relabel(a, DataType::Float64)))
}

/// One `list<element: int64>` per row.
pub fn i64_lists(name: &str, rows: Vec<Vec<i64>>) -> Column {
    let a = ListArray::from_iter_primitive::<arrow_array::types::Int64Type, _, _>(
        rows.into_iter().map(|r| Some(r.into_iter().map(Some).collect::<Vec<_>>())),
    );
    Column(name.into(), Arc::new(relabel(a, DataType::Int64)))
}

/// One `list<element: string>` per row.
pub fn string_lists(name: &str, rows: Vec<Vec<String>>) -> Column {
    let mut b = ListBuilder::new(StringBuilder::new()).with_field(element(DataType::Utf8));
    for r in rows {
        for s in r {
            b.values().append_value(s);
        }
        b.append(true);
    }
    Column(name.into(), Arc::new(b.finish()))
}

/// The list's item field renamed `element` (pyarrow's name; arrow-rs says `item`).
fn relabel(a: ListArray, dt: DataType) -> ListArray {
    let (_, offsets, values, nulls) = a.into_parts();
    ListArray::new(element(dt), offsets, values, nulls)
}

/// Write `cols` as one row group of a Snappy-compressed Parquet file with schema `metadata`.
pub fn write(path: &Path, cols: Vec<Column>, metadata: HashMap<String, String>) -> Result<()> {
    use parquet::arrow::ArrowWriter;
    use parquet::basic::Compression;
    use parquet::file::properties::WriterProperties;
    let bad = |e: String| DataError::invalid(path, e);
    let fields: Vec<Field> = cols.iter().map(|Column(n, a)| Field::new(n, a.data_type().clone(), true)).collect();
    let schema = Arc::new(Schema::new_with_metadata(fields, metadata));
    let batch = RecordBatch::try_new(schema.clone(), cols.into_iter().map(|c| c.1).collect())
        .map_err(|e| bad(e.to_string()))?;
    crate::atomic::ensure_parent(path)?;
    let tmp = crate::atomic::temp_path(path);
    let run = || -> Result<()> {
        let f = std::fs::File::create(&tmp).map_err(|e| DataError::io(&tmp, e))?;
        let props = WriterProperties::builder().set_compression(Compression::SNAPPY).build();
        let mut w = ArrowWriter::try_new(f, schema, Some(props)).map_err(|e| bad(e.to_string()))?;
        w.write(&batch).map_err(|e| bad(e.to_string()))?;
        w.close().map_err(|e| bad(e.to_string()))?;
        std::fs::rename(&tmp, path).map_err(|e| DataError::io(path, e))
    };
    run().inspect_err(|_| {
        let _ = std::fs::remove_file(&tmp);
    })
}
