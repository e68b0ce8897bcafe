//! NumPy `.npz` archives of float64 arrays, for `numpy.load`.
//!
//! Each array is a `.npy` file (format version 1.0) named `NAME.npy` inside a zip archive
//! of stored (uncompressed) entries, as `numpy.savez` writes it. A `.npy` file is
//!
//! ```text
//! "\x93NUMPY" 0x01 0x00 | HEADER_LEN (u16, little-endian) | header | data
//! header = "{'descr': '<f8', 'fortran_order': False, 'shape': (d0, d1, …), }"
//!          + growth-axis spaces + padding spaces + "\n"
//! data   = the values in C order (last index fastest), little-endian IEEE 754 binary64
//! ```
//!
//! with the header written as NumPy writes it: `21 − digits(d0)` spaces after the dict (room
//! for the first axis to grow in place; none for a 0-D array), then spaces so that
//! `10 + HEADER_LEN` is a multiple of 64 (the data is 64-byte aligned), counting the final
//! newline; when the text already ends on a boundary NumPy still adds 64.
//!
//! | symbol | meaning |
//! |---|---|
//! | `(d0, d1, …)` | the shape, Python's tuple repr: `()`, `(3,)`, `(2, 3, 4)` |
//! | `HEADER_LEN` | bytes of the header, padding and newline included |
//!
//! [`write_npz`] writes the archive to a temporary file beside the target and renames it
//! over the target once it is whole, so that a failed write leaves the target as it was.
use nalgebra::{DMatrix, DVector};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};

/// The `.npy` magic string and format version 1.0.
const MAGIC: &[u8; 8] = b"\x93NUMPY\x01\x00";
/// NumPy aligns the data of a `.npy` file to this many bytes.
const ALIGN: usize = 64;
/// Digits NumPy reserves for the growing axis (`GROWTH_AXIS_MAX_DIGITS`).
const GROWTH_AXIS_MAX_DIGITS: usize = 21;

/// Errors of building or writing an archive.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum NpzError {
    /// The values do not fill the shape.
    #[error("array of shape {shape:?} needs {expected} values, got {got}")]
    Shape {
        shape: Vec<usize>,
        expected: usize,
        got: usize,
    },
    /// An array name that cannot be an entry `NAME.npy` that `numpy.load` gives back as `NAME`.
    #[error("{}: array name `{name}` {reason}", .path.display())]
    Name {
        path: PathBuf,
        name: String,
        reason: &'static str,
    },
    /// A shape whose header does not fit the 65535 bytes of a version 1.0 header.
    #[error("{}: array `{name}`: {dims} dimensions do not fit a .npy 1.0 header", .path.display())]
    HeaderTooLong {
        path: PathBuf,
        name: String,
        dims: usize,
    },
    #[error("{}: {what}: {source}", .path.display())]
    Io {
        path: PathBuf,
        what: &'static str,
        #[source]
        source: std::io::Error,
    },
    #[error("{}: {what}: {source}", .path.display())]
    Zip {
        path: PathBuf,
        what: &'static str,
        #[source]
        source: zip::result::ZipError,
    },
}

/// A float64 array: its shape and its values in C order (last index fastest).
#[derive(Debug, Clone, PartialEq)]
pub struct Array {
    shape: Vec<usize>,
    data: Vec<f64>,
}

impl Array {
    /// `data` as an array of `shape` (C order); the product of `shape` must be `data.len()`
    /// (1 for the empty shape, a 0-D array).
    pub fn new(shape: Vec<usize>, data: Vec<f64>) -> Result<Self, NpzError> {
        let expected = shape.iter().try_fold(1usize, |n, &d| n.checked_mul(d));
        if expected != Some(data.len()) {
            return Err(NpzError::Shape {
                expected: expected.unwrap_or(usize::MAX),
                got: data.len(),
                shape,
            });
        }
        Ok(Self { shape, data })
    }

    /// A 0-D array (shape `()`).
    pub fn scalar(x: f64) -> Self {
        Self {
            shape: Vec::new(),
            data: vec![x],
        }
    }

    /// A 1-D array (shape `(n,)`).
    pub fn vector(data: &[f64]) -> Self {
        Self {
            shape: vec![data.len()],
            data: data.to_vec(),
        }
    }

    /// Vectors of `n` entries each as rows: shape `(len, n)`.
    pub fn rows(vectors: &[DVector<f64>], n: usize) -> Result<Self, NpzError> {
        let got: usize = vectors.iter().map(|v| v.len()).sum();
        if vectors.iter().any(|v| v.len() != n) {
            return Err(NpzError::Shape {
                shape: vec![vectors.len(), n],
                expected: vectors.len().saturating_mul(n),
                got,
            });
        }
        let mut data = Vec::with_capacity(got);
        for v in vectors {
            data.extend_from_slice(v.as_slice());
        }
        Self::new(vec![vectors.len(), n], data)
    }

    /// `rows × cols` matrices stacked along a first axis: shape `(len, rows, cols)`, entry
    /// `[k, i, j]` = `matrices[k][(i, j)]` (nalgebra stores columns first: transposed here).
    pub fn stack(matrices: &[DMatrix<f64>], rows: usize, cols: usize) -> Result<Self, NpzError> {
        let shape = vec![matrices.len(), rows, cols];
        if matrices.iter().any(|m| m.shape() != (rows, cols)) {
            return Err(NpzError::Shape {
                expected: matrices.len().saturating_mul(rows.saturating_mul(cols)),
                got: matrices.iter().map(|m| m.len()).sum(),
                shape,
            });
        }
        // Every matrix holds rows·cols values: the sum of their lengths is the product.
        let mut data = Vec::with_capacity(matrices.iter().map(|m| m.len()).sum());
        for m in matrices {
            for i in 0..rows {
                data.extend(m.row(i).iter());
            }
        }
        Self::new(shape, data)
    }

    pub fn shape(&self) -> &[usize] {
        &self.shape
    }

    /// The values in C order.
    pub fn data(&self) -> &[f64] {
        &self.data
    }
}

/// The `.npy` 1.0 header of a little-endian float64 C-order array of `shape`, magic string
/// to newline, as NumPy writes it (module docs); `None` when it exceeds 65535 bytes.
pub fn npy_header(shape: &[usize]) -> Option<Vec<u8>> {
    let dims = match shape {
        [] => "()".to_string(),
        [d] => format!("({d},)"),
        _ => format!(
            "({})",
            shape
                .iter()
                .map(usize::to_string)
                .collect::<Vec<_>>()
                .join(", ")
        ),
    };
    let mut text = format!("{{'descr': '<f8', 'fortran_order': False, 'shape': {dims}, }}");
    if let Some(first) = shape.first() {
        let digits = first.to_string().len();
        text.push_str(&" ".repeat(GROWTH_AXIS_MAX_DIGITS.saturating_sub(digits)));
    }
    // NumPy's padding: ALIGN − (prefix + text + newline) mod ALIGN, so 64 when aligned.
    let unpadded = MAGIC.len() + 2 + text.len() + 1;
    let pad = ALIGN - unpadded % ALIGN;
    let header_len = u16::try_from(text.len() + pad + 1).ok()?;
    let mut out = Vec::with_capacity(unpadded + pad);
    out.extend_from_slice(MAGIC);
    out.extend_from_slice(&header_len.to_le_bytes());
    out.extend_from_slice(text.as_bytes());
    out.resize(out.len() + pad, b' ');
    out.push(b'\n');
    Some(out)
}

/// The whole `.npy` file of `array`: header, then the values.
pub fn npy_bytes(array: &Array) -> Option<Vec<u8>> {
    let mut out = npy_header(&array.shape)?;
    out.reserve(8 * array.data.len());
    for x in &array.data {
        out.extend_from_slice(&x.to_le_bytes());
    }
    Some(out)
}

/// Checks that `path` can be written: its directory exists and takes a new file (one is
/// created there and removed), and `path` is not a directory. For a command to fail before
/// its work rather than after.
pub fn check_target(path: &Path) -> Result<(), NpzError> {
    let io = |what, source| NpzError::Io {
        path: path.to_path_buf(),
        what,
        source,
    };
    if path.is_dir() {
        return Err(io(
            "is a directory, not a file",
            std::io::Error::from(std::io::ErrorKind::IsADirectory),
        ));
    }
    let (file, probe) = create_temporary(path)?;
    drop(file);
    std::fs::remove_file(&probe).map_err(|e| io("removing the probe file", e))
}

/// Writes `arrays` as the archive `path` (entries `NAME.npy` in the given order), replacing
/// it whole: the archive is written to a temporary file beside `path`, flushed to disk and
/// renamed over `path`; on any error the temporary file is removed and `path` is unchanged.
/// Names must be unique, non-empty, and hold no `/`, `\` or NUL.
pub fn write_npz(path: &Path, arrays: &[(&str, &Array)]) -> Result<(), NpzError> {
    for (i, (name, _)) in arrays.iter().enumerate() {
        let reason = if name.is_empty() {
            Some("is empty")
        } else if name.contains(['/', '\\', '\0']) {
            Some("holds `/`, `\\` or NUL")
        } else if arrays[..i].iter().any(|(other, _)| other == name) {
            Some("is given twice")
        } else {
            None
        };
        if let Some(reason) = reason {
            return Err(NpzError::Name {
                path: path.to_path_buf(),
                name: name.to_string(),
                reason,
            });
        }
    }
    let (file, temporary) = create_temporary(path)?;
    let written = write_archive(path, file, arrays).and_then(|()| {
        std::fs::rename(&temporary, path).map_err(|source| NpzError::Io {
            path: path.to_path_buf(),
            what: "renaming the finished archive into place",
            source,
        })
    });
    if written.is_err() {
        let _ = std::fs::remove_file(&temporary);
    }
    written
}

fn write_archive(
    path: &Path,
    file: std::fs::File,
    arrays: &[(&str, &Array)],
) -> Result<(), NpzError> {
    let zip_error = |what| {
        move |source| NpzError::Zip {
            path: path.to_path_buf(),
            what,
            source,
        }
    };
    let mut zip = zip::ZipWriter::new(std::io::BufWriter::new(file));
    for (name, array) in arrays {
        let bytes = npy_bytes(array).ok_or_else(|| NpzError::HeaderTooLong {
            path: path.to_path_buf(),
            name: name.to_string(),
            dims: array.shape.len(),
        })?;
        let options = zip::write::SimpleFileOptions::default()
            .compression_method(zip::CompressionMethod::Stored)
            // ZIP64 only where an entry needs it (numpy.load reads both).
            .large_file(bytes.len() >= u32::MAX as usize);
        zip.start_file(format!("{name}.npy"), options)
            .map_err(zip_error("starting an entry"))?;
        zip.write_all(&bytes).map_err(|source| NpzError::Io {
            path: path.to_path_buf(),
            what: "writing an array",
            source,
        })?;
    }
    let buffered = zip.finish().map_err(zip_error("finishing the archive"))?;
    let file = buffered.into_inner().map_err(|e| NpzError::Io {
        path: path.to_path_buf(),
        what: "writing the archive",
        source: e.into_error(),
    })?;
    file.sync_all().map_err(|source| NpzError::Io {
        path: path.to_path_buf(),
        what: "flushing the archive to disk",
        source,
    })
}

/// A new file `.<name>.partial-<pid>-<n>` in `path`'s directory, and its path.
fn create_temporary(path: &Path) -> Result<(std::fs::File, PathBuf), NpzError> {
    let io = |what, source| NpzError::Io {
        path: path.to_path_buf(),
        what,
        source,
    };
    let name = path.file_name().ok_or_else(|| {
        io(
            "has no file name",
            std::io::Error::from(std::io::ErrorKind::InvalidInput),
        )
    })?;
    let dir = match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p,
        _ => Path::new("."),
    };
    static COUNT: AtomicUsize = AtomicUsize::new(0);
    loop {
        let n = COUNT.fetch_add(1, Ordering::Relaxed);
        let temporary = dir.join(format!(
            ".{}.partial-{}-{n}",
            name.to_string_lossy(),
            std::process::id()
        ));
        match std::fs::OpenOptions::new()
            .write(true)
            .create_new(true)
            .open(&temporary)
        {
            Ok(file) => return Ok((file, temporary)),
            Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => continue,
            Err(e) => return Err(io("cannot create a file in its directory", e)),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Splits a header into (HEADER_LEN, header text) after checking the magic string.
    fn parse(header: &[u8]) -> (usize, &str) {
        assert_eq!(&header[..6], b"\x93NUMPY", "magic");
        assert_eq!(&header[6..8], [1, 0], "version 1.0");
        let len = u16::from_le_bytes([header[8], header[9]]) as usize;
        assert_eq!(header.len(), 10 + len, "HEADER_LEN counts the rest");
        (len, std::str::from_utf8(&header[10..]).expect("ASCII"))
    }

    #[test]
    fn headers_follow_the_format_spec_for_0_1_and_3_dimensions() {
        for (shape, dict) in [
            (
                vec![],
                "{'descr': '<f8', 'fortran_order': False, 'shape': (), }",
            ),
            (
                vec![5],
                "{'descr': '<f8', 'fortran_order': False, 'shape': (5,), }",
            ),
            (
                vec![2, 3, 4],
                "{'descr': '<f8', 'fortran_order': False, 'shape': (2, 3, 4), }",
            ),
        ] {
            let header = npy_header(&shape).expect("fits");
            let (len, text) = parse(&header);
            assert_eq!(header.len() % 64, 0, "{shape:?}: data 64-byte aligned");
            assert!(text.starts_with(dict), "{shape:?}: {text:?}");
            assert!(text.ends_with('\n'), "{shape:?}");
            let padding = &text[dict.len()..len - 1];
            assert!(padding.bytes().all(|b| b == b' '), "{shape:?}: {text:?}");
            // NumPy 2.4 writes all three in 128 bytes (HEADER_LEN 118).
            assert_eq!(len, 118, "{shape:?}");
        }
    }

    #[test]
    fn the_padding_is_numpys() {
        // Growth-axis spaces: 21 − digits of the first axis, so the total does not move
        // with it (NumPy 2.4 writes 128 bytes for both).
        for shape in [[3usize, 4], [12_345_678_901, 3]] {
            let header = npy_header(&shape).expect("fits");
            assert_eq!(header.len(), 128, "{shape:?}");
        }
        // 36 axes of 1: dict, growth spaces and newline end on byte 192, and NumPy 2.4 still
        // pads 64 spaces (256 bytes).
        let header = npy_header(&[1; 36]).expect("fits");
        let (len, text) = parse(&header);
        assert_eq!(header.len(), 256);
        let dict_end = text.find('}').expect("dict") + 1;
        assert_eq!(len - 1 - dict_end, 20 + 64, "growth and padding spaces");
    }

    #[test]
    fn data_follows_the_header_little_endian_in_c_order() {
        let m = DMatrix::from_row_slice(2, 3, &[1.0, 2.0, 3.0, 4.0, 5.0, 6.0]);
        let array = Array::stack(&[m.clone(), -m], 2, 3).expect("shape");
        assert_eq!(array.shape(), [2, 2, 3]);
        let bytes = npy_bytes(&array).expect("fits");
        let data = &bytes[npy_header(&[2, 2, 3]).expect("fits").len()..];
        let values: Vec<f64> = data
            .chunks_exact(8)
            .map(|c| f64::from_le_bytes(c.try_into().expect("8 bytes")))
            .collect();
        assert_eq!(
            values,
            [1.0, 2.0, 3.0, 4.0, 5.0, 6.0, -1.0, -2.0, -3.0, -4.0, -5.0, -6.0]
        );
    }

    #[test]
    fn shapes_that_the_values_do_not_fill_are_refused() {
        match Array::new(vec![2, 3], vec![0.0; 5]) {
            Err(NpzError::Shape {
                shape,
                expected: 6,
                got: 5,
            }) => assert_eq!(shape, [2, 3]),
            other => panic!("{other:?}"),
        }
        let v = [DVector::zeros(2), DVector::zeros(3)];
        assert!(matches!(
            Array::rows(&v, 2),
            Err(NpzError::Shape {
                expected: 4,
                got: 5,
                ..
            })
        ));
        let m = [DMatrix::zeros(2, 2), DMatrix::zeros(2, 3)];
        assert!(matches!(
            Array::stack(&m, 2, 2),
            Err(NpzError::Shape {
                expected: 8,
                got: 10,
                ..
            })
        ));
        assert_eq!(Array::rows(&[], 4).expect("empty").shape(), [0, 4]);
        assert_eq!(Array::stack(&[], 3, 3).expect("empty").shape(), [0, 3, 3]);
        assert_eq!(Array::scalar(1.5).shape(), [] as [usize; 0]);
    }

    #[test]
    fn bad_names_are_refused_with_the_path_and_nothing_is_written() {
        let dir = std::env::temp_dir().join(format!("recede-npz-names-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("dir");
        let path = dir.join("x.npz");
        let a = Array::scalar(1.0);
        for (names, name, reason) in [
            (vec![""], "", "is empty"),
            (vec!["a/b"], "a/b", "holds `/`, `\\` or NUL"),
            (vec!["a", "a"], "a", "is given twice"),
        ] {
            let arrays: Vec<_> = names.iter().map(|n| (*n, &a)).collect();
            let err = write_npz(&path, &arrays).expect_err("refused");
            assert_eq!(
                err.to_string(),
                format!("{}: array name `{name}` {reason}", path.display())
            );
        }
        assert!(
            std::fs::read_dir(&dir).expect("dir").next().is_none(),
            "left a file"
        );
        std::fs::remove_dir_all(&dir).expect("clean up");
    }

    #[test]
    fn a_directory_that_cannot_take_the_file_fails_with_its_path_and_keeps_the_target() {
        let missing = Path::new("/nonexistent-recede-dir/out.npz");
        let err = check_target(missing).expect_err("no directory");
        assert!(
            err.to_string().starts_with(
                "/nonexistent-recede-dir/out.npz: cannot create a file in its directory: "
            ),
            "{err}"
        );
        let dir = std::env::temp_dir().join(format!("recede-npz-dir-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("dir");
        let err = check_target(&dir).expect_err("a directory");
        assert!(
            err.to_string()
                .starts_with(&format!("{}: is a directory, not a file", dir.display())),
            "{err}"
        );
        // The target is replaced whole, and no temporary file stays behind.
        let path = dir.join("t.npz");
        std::fs::write(&path, b"old").expect("old file");
        check_target(&path).expect("writable");
        write_npz(&path, &[("x", &Array::vector(&[1.0, 2.0]))]).expect("written");
        let bytes = std::fs::read(&path).expect("read");
        assert_eq!(&bytes[..4], b"PK\x03\x04", "a zip archive");
        let names: Vec<_> = std::fs::read_dir(&dir)
            .expect("dir")
            .map(|e| e.expect("entry").file_name())
            .collect();
        assert_eq!(names, ["t.npz"]);
        std::fs::remove_dir_all(&dir).expect("clean up");
    }
}
