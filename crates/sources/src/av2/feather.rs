//! Feather files (Arrow IPC file format, LZ4-frame compressed in Argoverse 2) read into
//! typed columns.
//!
//! A [`Table`] holds one whole file; its columns are read by name into `Vec<f64>`,
//! `Vec<i64>` or `Vec<String>`, with the storage types that Argoverse 2 (written by pandas
//! through pyarrow) uses: floats as `double` (or `float`), timestamps as `int64`, names
//! as `utf8`, `large_utf8` or dictionary-encoded strings (pandas categoricals). Every error
//! names the file, the column and, for a bad value, the row (0-based, as pandas shows it).

use std::io::Cursor;
use std::path::{Path, PathBuf};

use arrow_array::cast::AsArray;
use arrow_array::types::{
    Float16Type, Float32Type, Float64Type, Int8Type, Int16Type, Int32Type, Int64Type, UInt8Type,
    UInt16Type, UInt32Type, UInt64Type,
};
use arrow_array::{Array, RecordBatch};
use arrow_ipc::reader::FileReader;

use dataset::DataError;

/// One feather file, read whole.
#[derive(Debug)]
pub struct Table {
    path: PathBuf,
    names: Vec<String>,
    batches: Vec<RecordBatch>,
    rows: usize,
}

/// An error about a file, without a line (shared with the other sources).
pub(crate) use dataset::invalid;

/// Checks that the blocks the footer of an Arrow IPC file lists (record batches and
/// dictionaries) lie inside the file, before `arrow-ipc` reads them: its reader (60.2)
/// unwraps a negative block length (a panic) and allocates whatever length a block claims.
/// Files too short to hold a footer, or without the trailing magic, are left to the reader
/// (which reports them).
fn check_blocks(bytes: &[u8]) -> Result<(), String> {
    const MAGIC: &[u8] = b"ARROW1";
    let n = bytes.len();
    if n < 2 * MAGIC.len() + 4 || !bytes.ends_with(MAGIC) {
        return Ok(());
    }
    let at = n - MAGIC.len() - 4;
    let footer_len = i32::from_le_bytes([bytes[at], bytes[at + 1], bytes[at + 2], bytes[at + 3]]);
    let footer = usize::try_from(footer_len)
        .ok()
        .and_then(|len| at.checked_sub(len))
        .map(|start| &bytes[start..at])
        .ok_or_else(|| format!("the footer length {footer_len} does not fit the {n}-byte file"))?;
    let footer =
        arrow_ipc::root_as_footer(footer).map_err(|e| format!("unreadable footer: {e}"))?;
    let size = i64::try_from(n).unwrap_or(i64::MAX);
    for (kind, blocks) in [
        ("record batch", footer.recordBatches()),
        ("dictionary", footer.dictionaries()),
    ] {
        for (i, b) in blocks.iter().flatten().enumerate() {
            let (offset, meta, body) = (b.offset(), i64::from(b.metaDataLength()), b.bodyLength());
            let end = offset.checked_add(meta).and_then(|e| e.checked_add(body));
            if offset < 0 || meta < 0 || body < 0 || end.is_none_or(|e| e > size) {
                return Err(format!(
                    "{kind} block {i} (offset {offset}, {meta} metadata bytes, {body} body bytes) \
                     does not lie inside the {n}-byte file"
                ));
            }
        }
    }
    Ok(())
}

impl Table {
    /// Reads the feather file at `path` (all record batches).
    pub fn read(path: &Path) -> Result<Table, DataError> {
        let bytes = std::fs::read(path).map_err(|error| DataError::Read {
            path: path.to_path_buf(),
            error,
        })?;
        Table::from_bytes(path, bytes)
    }

    /// Parses the bytes of a feather file; `path` names it in errors.
    pub fn from_bytes(path: &Path, bytes: Vec<u8>) -> Result<Table, DataError> {
        let corrupt = |e: &dyn std::fmt::Display| {
            invalid(
                path,
                "",
                format!("not a readable feather (Arrow IPC) file: {e}"),
            )
        };
        check_blocks(&bytes).map_err(|e| corrupt(&e))?;
        let reader = FileReader::try_new(Cursor::new(bytes), None).map_err(|e| corrupt(&e))?;
        let names = reader
            .schema()
            .fields()
            .iter()
            .map(|f| f.name().clone())
            .collect();
        let mut batches = Vec::new();
        let mut rows = 0;
        for batch in reader {
            let batch = batch.map_err(|e| corrupt(&e))?;
            rows += batch.num_rows();
            batches.push(batch);
        }
        Ok(Table {
            path: path.to_path_buf(),
            names,
            batches,
            rows,
        })
    }

    /// The file read.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Number of rows.
    pub fn rows(&self) -> usize {
        self.rows
    }

    /// The column names, in file order.
    pub fn column_names(&self) -> &[String] {
        &self.names
    }

    fn index(&self, name: &str) -> Result<usize, DataError> {
        self.names.iter().position(|n| n == name).ok_or_else(|| {
            invalid(
                &self.path,
                format!("column `{name}`"),
                format!(
                    "missing; the file has the columns {}",
                    self.names.join(", ")
                ),
            )
        })
    }

    /// Calls `f(row, array, index in array)` for every row of column `name`, after checking
    /// that the value is not null.
    fn each<T>(
        &self,
        name: &str,
        mut f: impl FnMut(usize, &dyn Array, usize) -> Result<T, DataError>,
    ) -> Result<Vec<T>, DataError> {
        let col = self.index(name)?;
        let mut out = Vec::with_capacity(self.rows);
        let mut row = 0;
        for batch in &self.batches {
            let array = batch.column(col).as_ref();
            for i in 0..array.len() {
                if array.is_null(i) {
                    return Err(self.bad(name, row, "expected a value, found null"));
                }
                out.push(f(row, array, i)?);
                row += 1;
            }
        }
        Ok(out)
    }

    fn bad(&self, name: &str, row: usize, message: impl Into<String>) -> DataError {
        invalid(&self.path, format!("column `{name}`, row {row}"), message)
    }

    fn wrong_type(&self, name: &str, expected: &str, array: &dyn Array) -> DataError {
        invalid(
            &self.path,
            format!("column `{name}`"),
            format!("expected {expected}, found {}", array.data_type()),
        )
    }

    /// Column `name` as `f64` (stored as `double`, `float` or `halffloat`); values must be
    /// finite.
    pub fn f64_column(&self, name: &str) -> Result<Vec<f64>, DataError> {
        self.each(name, |row, a, i| {
            let v = if let Some(p) = a.as_primitive_opt::<Float64Type>() {
                p.value(i)
            } else if let Some(p) = a.as_primitive_opt::<Float32Type>() {
                f64::from(p.value(i))
            } else if let Some(p) = a.as_primitive_opt::<Float16Type>() {
                p.value(i).to_f64()
            } else {
                return Err(self.wrong_type(name, "floating-point numbers", a));
            };
            if v.is_finite() {
                Ok(v)
            } else {
                Err(self.bad(name, row, format!("expected a finite number, found {v}")))
            }
        })
    }

    /// Column `name` as `i64` (stored as any integer type that fits).
    pub fn i64_column(&self, name: &str) -> Result<Vec<i64>, DataError> {
        self.each(name, |row, a, i| {
            let v = integer_at(a, i).ok_or_else(|| self.wrong_type(name, "integers", a))?;
            i64::try_from(v)
                .map_err(|_| self.bad(name, row, format!("{v} does not fit in a 64-bit integer")))
        })
    }

    /// Column `name` as strings (`utf8`, `large_utf8`, or dictionary-encoded strings).
    pub fn string_column(&self, name: &str) -> Result<Vec<String>, DataError> {
        // Dictionaries: decode the values once per batch.
        let col = self.index(name)?;
        let mut out = Vec::with_capacity(self.rows);
        let mut row = 0;
        for batch in &self.batches {
            let array = batch.column(col).as_ref();
            if let Some(dict) = array.as_any_dictionary_opt() {
                let values = dict.values();
                let strings: Vec<String> = if let Some(s) = values.as_string_opt::<i32>() {
                    (0..s.len()).map(|k| s.value(k).to_owned()).collect()
                } else if let Some(s) = values.as_string_opt::<i64>() {
                    (0..s.len()).map(|k| s.value(k).to_owned()).collect()
                } else {
                    return Err(self.wrong_type(name, "strings", array));
                };
                let keys = dict.keys();
                for i in 0..array.len() {
                    if array.is_null(i) {
                        return Err(self.bad(name, row, "expected a value, found null"));
                    }
                    // Keys are validated against the dictionary by the reader; read them
                    // as integers without assuming so.
                    let key = integer_at(keys, i)
                        .and_then(|k| usize::try_from(k).ok())
                        .and_then(|k| strings.get(k));
                    match key {
                        Some(s) => out.push(s.clone()),
                        None => {
                            return Err(self.bad(name, row, "dictionary key out of range"));
                        }
                    }
                    row += 1;
                }
                continue;
            }
            for i in 0..array.len() {
                if array.is_null(i) {
                    return Err(self.bad(name, row, "expected a value, found null"));
                }
                let s = if let Some(s) = array.as_string_opt::<i32>() {
                    s.value(i)
                } else if let Some(s) = array.as_string_opt::<i64>() {
                    s.value(i)
                } else {
                    return Err(self.wrong_type(name, "strings", array));
                };
                out.push(s.to_owned());
                row += 1;
            }
        }
        Ok(out)
    }
}

/// The integer at `i` of an integer array of any width.
fn integer_at(a: &dyn Array, i: usize) -> Option<i128> {
    macro_rules! try_int {
        ($($t:ty),*) => {
            $(if let Some(p) = a.as_primitive_opt::<$t>() {
                return Some(i128::from(p.value(i)));
            })*
        };
    }
    try_int!(
        Int64Type, Int32Type, Int16Type, Int8Type, UInt64Type, UInt32Type, UInt16Type, UInt8Type
    );
    None
}
