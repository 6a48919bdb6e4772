//! NumPy `.npy` (format 1.0) files written as a stream: the header names the final shape, then the
//! rows follow one frame at a time, so a long episode never sits in memory. `numpy.load(path,
//! mmap_mode="r")` maps the result.

use std::io::Write;
use std::path::{Path, PathBuf};

use anyhow::Context;

/// Element types ropa writes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Dtype {
    /// `|u1`.
    U8,
    /// `<f4`.
    F32,
}

impl Dtype {
    fn descr(self) -> &'static str {
        match self {
            Dtype::U8 => "|u1",
            Dtype::F32 => "<f4",
        }
    }
    fn size(self) -> usize {
        match self {
            Dtype::U8 => 1,
            Dtype::F32 => 4,
        }
    }
}

/// The `.npy` header for `shape` (C order), padded to a multiple of 64 bytes.
pub fn header(dtype: Dtype, shape: &[usize]) -> Vec<u8> {
    let dims = match shape {
        [one] => format!("({one},)"),
        _ => format!(
            "({})",
            shape
                .iter()
                .map(|d| d.to_string())
                .collect::<Vec<_>>()
                .join(", ")
        ),
    };
    let mut text = format!(
        "{{'descr': '{}', 'fortran_order': False, 'shape': {dims}, }}",
        dtype.descr()
    );
    // magic (6) + version (2) + header length (2) + text, padded with spaces and ended by '\n'
    while (10 + text.len() + 1) % 64 != 0 {
        text.push(' ');
    }
    text.push('\n');
    let mut bytes = Vec::with_capacity(10 + text.len());
    bytes.extend_from_slice(b"\x93NUMPY\x01\x00");
    // headers ropa writes are far below 64 KiB (a handful of dimensions)
    bytes.extend_from_slice(&(text.len() as u16).to_le_bytes());
    bytes.extend_from_slice(text.as_bytes());
    bytes
}

/// A `.npy` file being written frame by frame; [`NpyWriter::finish`] checks that exactly the
/// announced number of elements arrived.
pub struct NpyWriter {
    path: PathBuf,
    out: std::io::BufWriter<std::fs::File>,
    dtype: Dtype,
    expected: usize,
    written: usize,
}

impl NpyWriter {
    /// Create `path` (which must not exist yet: callers write into a fresh temporary directory).
    pub fn create(path: &Path, dtype: Dtype, shape: &[usize]) -> anyhow::Result<NpyWriter> {
        let file = std::fs::OpenOptions::new()
            .write(true)
            .create_new(true)
            .open(path)
            .with_context(|| format!("creating {}", path.display()))?;
        let mut out = std::io::BufWriter::with_capacity(1 << 20, file);
        out.write_all(&header(dtype, shape))
            .with_context(|| format!("writing {}", path.display()))?;
        Ok(NpyWriter {
            path: path.to_path_buf(),
            out,
            dtype,
            expected: shape.iter().product(),
            written: 0,
        })
    }

    /// Append u8 elements.
    pub fn write_u8(&mut self, data: &[u8]) -> anyhow::Result<()> {
        anyhow::ensure!(
            self.dtype == Dtype::U8,
            "{}: not a u8 array",
            self.path.display()
        );
        self.written += data.len();
        self.out
            .write_all(data)
            .with_context(|| format!("writing {}", self.path.display()))
    }

    /// Append f32 elements (little endian).
    pub fn write_f32(&mut self, data: &[f32]) -> anyhow::Result<()> {
        anyhow::ensure!(
            self.dtype == Dtype::F32,
            "{}: not an f32 array",
            self.path.display()
        );
        self.written += data.len();
        let mut buf = Vec::with_capacity(data.len() * self.dtype.size());
        for v in data {
            buf.extend_from_slice(&v.to_le_bytes());
        }
        self.out
            .write_all(&buf)
            .with_context(|| format!("writing {}", self.path.display()))
    }

    /// Flush and check the element count.
    pub fn finish(mut self) -> anyhow::Result<()> {
        anyhow::ensure!(
            self.written == self.expected,
            "{}: wrote {} elements, the header announces {}",
            self.path.display(),
            self.written,
            self.expected
        );
        self.out
            .flush()
            .with_context(|| format!("writing {}", self.path.display()))?;
        self.out
            .get_ref()
            .sync_all()
            .with_context(|| format!("syncing {}", self.path.display()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn header_is_aligned_and_names_the_shape() {
        for shape in [vec![3usize], vec![120, 128, 128, 3], vec![0, 5]] {
            let h = header(Dtype::F32, &shape);
            assert_eq!(h.len() % 64, 0);
            let text = String::from_utf8_lossy(&h[10..]);
            assert!(text.contains("'<f4'"), "{text}");
            assert!(text.ends_with('\n'));
        }
        let h = header(Dtype::U8, &[7]);
        assert!(String::from_utf8_lossy(&h).contains("'shape': (7,)"));
    }

    #[test]
    fn element_count_is_checked() {
        let dir = std::env::temp_dir().join(format!("ropa-npy-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("a.npy");
        let _ = std::fs::remove_file(&path);
        let mut w = NpyWriter::create(&path, Dtype::U8, &[2, 2]).unwrap();
        w.write_u8(&[1, 2, 3]).unwrap();
        assert!(w.finish().is_err());
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
