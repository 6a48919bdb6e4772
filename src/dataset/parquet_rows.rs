//! Rows of any parquet file as its leaf columns (values with their definition and repetition
//! levels), so that rows can be copied into another file value for value, whatever their schema —
//! the columns of a LeRobot dataset that ropa does not know travel through it unchanged — and so that
//! single values of known columns can be replaced in place.
//!
//! A leaf's values are kept in their physical type; a row is the run of levels that starts at a
//! repetition level 0 (one level per row for a leaf that does not repeat).

use std::path::Path;
use std::sync::Arc;

use parquet::basic::Type as PhysicalType;
use parquet::column::reader::{ColumnReader, ColumnReaderImpl};
use parquet::data_type::{
    BoolType, ByteArray, ByteArrayType, DataType, DoubleType, FixedLenByteArray,
    FixedLenByteArrayType, FloatType, Int32Type, Int64Type, Int96, Int96Type,
};
use parquet::file::metadata::KeyValue;
use parquet::file::properties::WriterProperties;
use parquet::file::reader::FileReader;
use parquet::file::serialized_reader::SerializedFileReader;
use parquet::file::writer::SerializedFileWriter;
use parquet::schema::types::{SchemaDescriptor, Type, TypePtr};

use super::lerobot::LerobotError;

fn fail<T>(path: &Path, field: &str, what: impl Into<String>) -> Result<T, LerobotError> {
    Err(LerobotError {
        path: path.to_path_buf(),
        field: (!field.is_empty()).then(|| field.to_string()),
        what: what.into(),
    })
}

fn pq<T>(path: &Path, r: parquet::errors::Result<T>) -> Result<T, LerobotError> {
    r.or_else(|e| fail(path, "", e.to_string()))
}

/// A leaf column's values, in its physical type.
#[derive(Debug, Clone, PartialEq)]
pub enum Values {
    Bool(Vec<bool>),
    I32(Vec<i32>),
    I64(Vec<i64>),
    I96(Vec<Int96>),
    F32(Vec<f32>),
    F64(Vec<f64>),
    Bytes(Vec<ByteArray>),
    Fixed(Vec<FixedLenByteArray>),
}

macro_rules! each {
    ($v:expr, $x:ident => $e:expr) => {
        match $v {
            Values::Bool($x) => $e,
            Values::I32($x) => $e,
            Values::I64($x) => $e,
            Values::I96($x) => $e,
            Values::F32($x) => $e,
            Values::F64($x) => $e,
            Values::Bytes($x) => $e,
            Values::Fixed($x) => $e,
        }
    };
}

macro_rules! same {
    ($a:expr, $b:expr, $x:ident, $y:ident => $e:expr) => {
        match ($a, $b) {
            (Values::Bool($x), Values::Bool($y)) => $e,
            (Values::I32($x), Values::I32($y)) => $e,
            (Values::I64($x), Values::I64($y)) => $e,
            (Values::I96($x), Values::I96($y)) => $e,
            (Values::F32($x), Values::F32($y)) => $e,
            (Values::F64($x), Values::F64($y)) => $e,
            (Values::Bytes($x), Values::Bytes($y)) => $e,
            (Values::Fixed($x), Values::Fixed($y)) => $e,
            _ => false,
        }
    };
}

impl Values {
    fn empty(t: PhysicalType) -> Values {
        match t {
            PhysicalType::BOOLEAN => Values::Bool(Vec::new()),
            PhysicalType::INT32 => Values::I32(Vec::new()),
            PhysicalType::INT64 => Values::I64(Vec::new()),
            PhysicalType::INT96 => Values::I96(Vec::new()),
            PhysicalType::FLOAT => Values::F32(Vec::new()),
            PhysicalType::DOUBLE => Values::F64(Vec::new()),
            PhysicalType::BYTE_ARRAY => Values::Bytes(Vec::new()),
            PhysicalType::FIXED_LEN_BYTE_ARRAY => Values::Fixed(Vec::new()),
        }
    }

    fn len(&self) -> usize {
        each!(self, v => v.len())
    }

    /// Appends `other[range]` (the same type).
    fn extend_from(&mut self, other: &Values, range: std::ops::Range<usize>) -> bool {
        same!(self, other, a, b => { a.extend_from_slice(&b[range]); true })
    }

    /// Replaces `self[at..at + n]` by numbers, converted to the leaf's type (numeric leaves only).
    fn set_numbers(&mut self, at: usize, new: &[f64]) -> bool {
        let range = at..at + new.len();
        if range.end > self.len() {
            return false;
        }
        match self {
            Values::F32(v) => v[range]
                .iter_mut()
                .zip(new)
                .for_each(|(a, b)| *a = *b as f32),
            Values::F64(v) => v[range].copy_from_slice(new),
            Values::I64(v) => v[range]
                .iter_mut()
                .zip(new)
                .for_each(|(a, b)| *a = b.round() as i64),
            Values::I32(v) => v[range]
                .iter_mut()
                .zip(new)
                .for_each(|(a, b)| *a = b.round() as i32),
            _ => return false,
        }
        true
    }

    /// The values `range` as numbers (numeric leaves only).
    pub fn numbers(&self, range: std::ops::Range<usize>) -> Option<Vec<f64>> {
        Some(match self {
            Values::F32(v) => v.get(range)?.iter().map(|&x| f64::from(x)).collect(),
            Values::F64(v) => v.get(range)?.to_vec(),
            Values::I64(v) => v.get(range)?.iter().map(|&x| x as f64).collect(),
            Values::I32(v) => v.get(range)?.iter().map(|&x| f64::from(x)).collect(),
            _ => return None,
        })
    }
}

/// One leaf column over a run of rows.
#[derive(Debug, Clone, PartialEq)]
pub struct Leaf {
    /// The leaf's dotted path (`observation.state.list.element`).
    pub path: Vec<String>,
    pub values: Values,
    /// Definition levels (`None` for a required leaf outside any optional or repeated group).
    pub def: Option<Vec<i16>>,
    /// Repetition levels (`None` for a leaf that does not repeat).
    pub rep: Option<Vec<i16>>,
    pub max_def: i16,
    /// Per row, where its levels and its values start; one more entry for the end.
    starts: Vec<(usize, usize)>,
}

impl Leaf {
    fn new(
        path: Vec<String>,
        values: Values,
        def: Option<Vec<i16>>,
        rep: Option<Vec<i16>>,
        max_def: i16,
    ) -> Leaf {
        let mut leaf = Leaf {
            path,
            values,
            def,
            rep,
            max_def,
            starts: Vec::new(),
        };
        leaf.index();
        leaf
    }

    fn index(&mut self) {
        let levels = self
            .def
            .as_ref()
            .map_or_else(|| self.values.len(), Vec::len);
        let mut starts = Vec::new();
        let mut v = 0;
        for l in 0..levels {
            if self.rep.as_ref().is_none_or(|r| r[l] == 0) {
                starts.push((l, v));
            }
            if self.def.as_ref().is_none_or(|d| d[l] == self.max_def) {
                v += 1;
            }
        }
        starts.push((levels, v));
        self.starts = starts;
    }

    /// The number of rows.
    pub fn rows(&self) -> usize {
        self.starts.len() - 1
    }

    /// The value indices of row `r`.
    pub fn row_values(&self, r: usize) -> std::ops::Range<usize> {
        self.starts[r].1..self.starts[r + 1].1
    }

    /// An empty leaf of the same column.
    fn empty_like(&self) -> Leaf {
        Leaf::new(
            self.path.clone(),
            Values::empty(match self.values {
                Values::Bool(_) => PhysicalType::BOOLEAN,
                Values::I32(_) => PhysicalType::INT32,
                Values::I64(_) => PhysicalType::INT64,
                Values::I96(_) => PhysicalType::INT96,
                Values::F32(_) => PhysicalType::FLOAT,
                Values::F64(_) => PhysicalType::DOUBLE,
                Values::Bytes(_) => PhysicalType::BYTE_ARRAY,
                Values::Fixed(_) => PhysicalType::FIXED_LEN_BYTE_ARRAY,
            }),
            self.def.as_ref().map(|_| Vec::new()),
            self.rep.as_ref().map(|_| Vec::new()),
            self.max_def,
        )
    }

    /// Appends rows `rows` of `other` (the same column).
    fn extend_rows(&mut self, other: &Leaf, rows: std::ops::Range<usize>) -> bool {
        let (l0, v0) = other.starts[rows.start];
        let (l1, v1) = other.starts[rows.end];
        if !self.values.extend_from(&other.values, v0..v1) {
            return false;
        }
        if let (Some(a), Some(b)) = (self.def.as_mut(), other.def.as_ref()) {
            a.extend_from_slice(&b[l0..l1]);
        }
        if let (Some(a), Some(b)) = (self.rep.as_mut(), other.rep.as_ref()) {
            a.extend_from_slice(&b[l0..l1]);
        }
        self.index();
        true
    }

    /// Replaces row `r`'s values by `new` (as many as it holds).
    pub fn set_row(&mut self, r: usize, new: &[f64]) -> Result<(), String> {
        let range = self.row_values(r);
        if range.len() != new.len() {
            return Err(format!(
                "{}: row {r} holds {} values, not {}",
                self.path.join("."),
                range.len(),
                new.len()
            ));
        }
        if self.values.set_numbers(range.start, new) {
            Ok(())
        } else {
            Err(format!("{}: not a numeric column", self.path.join(".")))
        }
    }

    /// Replaces row `r`'s one byte-array value.
    pub fn set_bytes(&mut self, r: usize, new: Vec<u8>) -> Result<(), String> {
        let range = self.row_values(r);
        match &mut self.values {
            Values::Bytes(v) if range.len() == 1 => {
                v[range.start] = ByteArray::from(new);
                Ok(())
            }
            _ => Err(format!(
                "{}: row {r} is not one byte array",
                self.path.join(".")
            )),
        }
    }
}

/// Rows of a file: every leaf over the same rows.
#[derive(Debug, Clone)]
pub struct Rows {
    pub leaves: Vec<Leaf>,
}

impl Rows {
    /// The number of rows.
    pub fn len(&self) -> usize {
        self.leaves.first().map_or(0, Leaf::rows)
    }

    /// Whether there are no rows.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The leaves of the top-level column `name`.
    pub fn column(&self, name: &str) -> Vec<usize> {
        (0..self.leaves.len())
            .filter(|&i| self.leaves[i].path.first().is_some_and(|p| p == name))
            .collect()
    }

    /// The one leaf of column `name` (its `.bytes` leaf for a struct image column).
    pub fn leaf(&self, name: &str) -> Option<usize> {
        let cols = self.column(name);
        match cols.as_slice() {
            [one] => Some(*one),
            _ => cols
                .into_iter()
                .find(|&i| self.leaves[i].path.last().is_some_and(|p| p == "bytes")),
        }
    }

    /// The rows `keep` (indices, in order) of these rows.
    pub fn select(&self, keep: &[usize]) -> Rows {
        let mut out = Rows {
            leaves: self.leaves.iter().map(Leaf::empty_like).collect(),
        };
        for (o, l) in out.leaves.iter_mut().zip(&self.leaves) {
            let mut k = 0;
            while k < keep.len() {
                // runs of consecutive rows at once
                let start = keep[k];
                let mut end = start + 1;
                while k + 1 < keep.len() && keep[k + 1] == end {
                    end += 1;
                    k += 1;
                }
                o.extend_rows(l, start..end);
                k += 1;
            }
        }
        out
    }

    /// Appends the rows of `other` (the same columns).
    pub fn append(&mut self, other: &Rows) -> bool {
        if self.leaves.len() != other.leaves.len() {
            return false;
        }
        self.leaves
            .iter_mut()
            .zip(&other.leaves)
            .all(|(a, b)| a.path == b.path && a.extend_rows(b, 0..b.rows()))
    }

    /// Adds a required int64 column at the end (its schema field is [`int64_field`]).
    pub fn push_i64(&mut self, name: &str, values: Vec<i64>) {
        self.leaves.push(Leaf::new(
            vec![name.to_string()],
            Values::I64(values),
            None,
            None,
            0,
        ));
    }
}

/// A required int64 field (for [`Rows::push_i64`]).
pub fn int64_field(name: &str) -> parquet::errors::Result<TypePtr> {
    Ok(Arc::new(
        Type::primitive_type_builder(name, PhysicalType::INT64)
            .with_repetition(parquet::basic::Repetition::REQUIRED)
            .build()?,
    ))
}

/// A leaf's values, definition and repetition levels.
type LeafParts = (Values, Option<Vec<i16>>, Option<Vec<i16>>);

fn read_leaf<T: DataType>(
    mut r: ColumnReaderImpl<T>,
    rows: usize,
    def: bool,
    rep: bool,
    wrap: fn(Vec<T::T>) -> Values,
) -> parquet::errors::Result<LeafParts>
where
    T::T: Clone,
{
    let (mut d, mut p, mut v) = (Vec::new(), Vec::new(), Vec::new());
    let mut read = 0;
    while read < rows {
        let (n, _, _) = r.read_records(
            rows - read,
            def.then_some(&mut d),
            rep.then_some(&mut p),
            &mut v,
        )?;
        if n == 0 {
            break;
        }
        read += n;
    }
    Ok((wrap(v), def.then_some(d), rep.then_some(p)))
}

/// Every leaf of row group `g` of an open file.
pub fn read_row_group(
    path: &Path,
    reader: &SerializedFileReader<std::fs::File>,
    g: usize,
) -> Result<Rows, LerobotError> {
    let group = pq(path, reader.get_row_group(g))?;
    let rows = group.metadata().num_rows() as usize;
    let schema = reader.metadata().file_metadata().schema_descr();
    let mut leaves = Vec::with_capacity(schema.num_columns());
    for i in 0..schema.num_columns() {
        let c = schema.column(i);
        let (def, rep) = (c.max_def_level() > 0, c.max_rep_level() > 0);
        let r = pq(path, group.get_column_reader(i))?;
        let (values, d, p) = pq(
            path,
            match r {
                ColumnReader::BoolColumnReader(r) => {
                    read_leaf::<BoolType>(r, rows, def, rep, Values::Bool)
                }
                ColumnReader::Int32ColumnReader(r) => {
                    read_leaf::<Int32Type>(r, rows, def, rep, Values::I32)
                }
                ColumnReader::Int64ColumnReader(r) => {
                    read_leaf::<Int64Type>(r, rows, def, rep, Values::I64)
                }
                ColumnReader::Int96ColumnReader(r) => {
                    read_leaf::<Int96Type>(r, rows, def, rep, Values::I96)
                }
                ColumnReader::FloatColumnReader(r) => {
                    read_leaf::<FloatType>(r, rows, def, rep, Values::F32)
                }
                ColumnReader::DoubleColumnReader(r) => {
                    read_leaf::<DoubleType>(r, rows, def, rep, Values::F64)
                }
                ColumnReader::ByteArrayColumnReader(r) => {
                    read_leaf::<ByteArrayType>(r, rows, def, rep, Values::Bytes)
                }
                ColumnReader::FixedLenByteArrayColumnReader(r) => {
                    read_leaf::<FixedLenByteArrayType>(r, rows, def, rep, Values::Fixed)
                }
            },
        )?;
        let leaf = Leaf::new(c.path().parts().to_vec(), values, d, p, c.max_def_level());
        if leaf.rows() != rows {
            return fail(
                path,
                &c.path().string(),
                format!(
                    "row group {g}: {} rows, the metadata says {rows}",
                    leaf.rows()
                ),
            );
        }
        leaves.push(leaf);
    }
    Ok(Rows { leaves })
}

/// An open parquet file.
pub fn open(path: &Path) -> Result<SerializedFileReader<std::fs::File>, LerobotError> {
    let f = std::fs::File::open(path).or_else(|e| fail(path, "", e.to_string()))?;
    pq(path, SerializedFileReader::new(f))
}

/// A file's schema with fields added at the end.
pub fn schema_with(
    schema: &SchemaDescriptor,
    added: Vec<TypePtr>,
) -> parquet::errors::Result<TypePtr> {
    let root = schema.root_schema();
    let mut fields = root.get_fields().to_vec();
    fields.extend(added);
    Ok(Arc::new(
        Type::group_type_builder(root.name())
            .with_fields(fields)
            .build()?,
    ))
}

/// A new parquet file of row groups written leaf by leaf (snappy, like LeRobot's).
pub struct RowsWriter {
    path: std::path::PathBuf,
    writer: SerializedFileWriter<std::fs::File>,
}

fn write_leaf<T: DataType>(
    col: &mut parquet::file::writer::SerializedColumnWriter<'_>,
    values: &[T::T],
    leaf: &Leaf,
) -> parquet::errors::Result<()> {
    col.typed::<T>()
        .write_batch(values, leaf.def.as_deref(), leaf.rep.as_deref())
        .map(|_| ())
}

impl RowsWriter {
    pub fn create(
        path: &Path,
        schema: TypePtr,
        metadata: Vec<KeyValue>,
    ) -> Result<Self, LerobotError> {
        if let Some(parent) = path.parent() {
            std::fs::create_dir_all(parent).or_else(|e| fail(parent, "", e.to_string()))?;
        }
        let file = std::fs::File::create(path).or_else(|e| fail(path, "", e.to_string()))?;
        let props = WriterProperties::builder()
            .set_compression(parquet::basic::Compression::SNAPPY)
            .set_key_value_metadata((!metadata.is_empty()).then_some(metadata))
            .build();
        let writer = pq(
            path,
            SerializedFileWriter::new(file, schema, Arc::new(props)),
        )?;
        Ok(RowsWriter {
            path: path.to_path_buf(),
            writer,
        })
    }

    /// Writes `rows` as one row group, leaf by leaf in the schema's order.
    pub fn row_group(&mut self, rows: &Rows) -> Result<(), LerobotError> {
        let path = self.path.clone();
        let mut rg = pq(&path, self.writer.next_row_group())?;
        for leaf in &rows.leaves {
            let Some(mut col) = pq(&path, rg.next_column())? else {
                return fail(&path, &leaf.path.join("."), "more leaves than the schema");
            };
            let r = match &leaf.values {
                Values::Bool(v) => write_leaf::<BoolType>(&mut col, v, leaf),
                Values::I32(v) => write_leaf::<Int32Type>(&mut col, v, leaf),
                Values::I64(v) => write_leaf::<Int64Type>(&mut col, v, leaf),
                Values::I96(v) => write_leaf::<Int96Type>(&mut col, v, leaf),
                Values::F32(v) => write_leaf::<FloatType>(&mut col, v, leaf),
                Values::F64(v) => write_leaf::<DoubleType>(&mut col, v, leaf),
                Values::Bytes(v) => write_leaf::<ByteArrayType>(&mut col, v, leaf),
                Values::Fixed(v) => write_leaf::<FixedLenByteArrayType>(&mut col, v, leaf),
            };
            pq(&path, r)?;
            pq(&path, col.close())?;
        }
        if pq(&path, rg.next_column())?.is_some() {
            return fail(&path, "", "fewer leaves than the schema");
        }
        pq(&path, rg.close())?;
        Ok(())
    }

    /// Bytes written so far.
    pub fn bytes_written(&self) -> usize {
        self.writer.bytes_written()
    }

    pub fn close(self) -> Result<(), LerobotError> {
        pq(&self.path, self.writer.close()).map(|_| ())
    }
}
