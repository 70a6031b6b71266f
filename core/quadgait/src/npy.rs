//! Reading 2-D arrays from NumPy's `.npy` files: recorded observation logs for the policy
//! runtime (`examples/policy_decide.rs`) and the parity tests.
//!
//! Only what such logs use: format versions 1–3, C order, little-endian `f4` or `f8`, two
//! dimensions. Anything else is an [`Error::DataFile`] naming what differs.

use std::path::Path;

use crate::error::{Error, Result};

/// A 2-D array read from a `.npy` file, as f64 (f32 values convert exactly).
#[derive(Debug, Clone, PartialEq)]
pub struct Matrix {
    /// Rows.
    pub rows: usize,
    /// Columns.
    pub cols: usize,
    /// The values in row order.
    pub data: Vec<f64>,
}

impl Matrix {
    /// Row `i`.
    #[must_use]
    pub fn row(&self, i: usize) -> &[f64] {
        &self.data[i * self.cols..(i + 1) * self.cols]
    }
}

const MAGIC: &[u8] = b"\x93NUMPY";

/// Reads the 2-D array in the `.npy` file at `path`.
///
/// # Errors
/// [`Error::DataFile`] for an unreadable file or one this reader does not take.
pub fn read_matrix(path: &Path) -> Result<Matrix> {
    let name = path.display().to_string();
    let bytes =
        std::fs::read(path).map_err(|e| data_error(&name, format!("cannot be read: {e}")))?;
    parse_matrix(&bytes, &name)
}

fn data_error(source: &str, reason: impl Into<String>) -> Error {
    Error::DataFile {
        source_name: source.to_owned(),
        reason: reason.into(),
    }
}

/// Parses the bytes of a `.npy` file (`source` names it in errors).
///
/// # Errors
/// As [`read_matrix`].
pub fn parse_matrix(bytes: &[u8], source: &str) -> Result<Matrix> {
    let fail = |reason: String| data_error(source, reason);
    if bytes.len() < 10 || &bytes[..6] != MAGIC {
        return Err(fail("is not a .npy file (no NUMPY magic)".into()));
    }
    let (header_len, start) = match bytes[6] {
        1 => (usize::from(u16::from_le_bytes([bytes[8], bytes[9]])), 10),
        2 | 3 if bytes.len() >= 12 => (
            u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]) as usize,
            12,
        ),
        v => {
            return Err(fail(format!(
                "has .npy format version {v}, expected 1, 2 or 3"
            )))
        }
    };
    let header = bytes
        .get(start..start + header_len)
        .and_then(|h| std::str::from_utf8(h).ok())
        .ok_or_else(|| fail("has a truncated or non-text header".into()))?;
    let field = |key: &str| -> Result<&str> {
        let at = header
            .find(&format!("'{key}':"))
            .ok_or_else(|| fail(format!("header lacks {key:?}")))?;
        Ok(header[at + key.len() + 3..].trim_start())
    };
    let descr = field("descr")?;
    let width = if descr.starts_with("'<f4'") {
        4
    } else if descr.starts_with("'<f8'") {
        8
    } else {
        let end = descr.find(',').unwrap_or(descr.len());
        return Err(fail(format!(
            "holds dtype {}, expected little-endian f4 or f8",
            &descr[..end]
        )));
    };
    if !field("fortran_order")?.starts_with("False") {
        return Err(fail("is in Fortran order, expected C order".into()));
    }
    let shape = field("shape")?;
    let inner = shape
        .strip_prefix('(')
        .and_then(|s| s.split(')').next())
        .ok_or_else(|| fail("has a malformed shape".into()))?;
    let dims: Vec<usize> = inner
        .split(',')
        .map(str::trim)
        .filter(|s| !s.is_empty())
        .map(|s| {
            s.parse()
                .map_err(|_| fail(format!("has a malformed shape ({inner})")))
        })
        .collect::<Result<_>>()?;
    let [rows, cols] = dims[..] else {
        return Err(fail(format!("has shape ({inner}), expected 2-D")));
    };
    let body = &bytes[start + header_len..];
    let count = rows
        .checked_mul(cols)
        .ok_or_else(|| fail("has an impossible shape".into()))?;
    if body.len() != count * width {
        return Err(fail(format!(
            "holds {} bytes of data, expected {} for shape ({rows}, {cols})",
            body.len(),
            count * width
        )));
    }
    let data = if width == 4 {
        body.chunks_exact(4)
            .map(|c| f64::from(f32::from_le_bytes([c[0], c[1], c[2], c[3]])))
            .collect()
    } else {
        body.chunks_exact(8)
            .map(|c| f64::from_le_bytes([c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7]]))
            .collect()
    };
    Ok(Matrix { rows, cols, data })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn npy(descr: &str, shape: &str, body: &[u8]) -> Vec<u8> {
        let mut header =
            format!("{{'descr': '{descr}', 'fortran_order': False, 'shape': {shape}, }}");
        while (10 + header.len() + 1) % 64 != 0 {
            header.push(' ');
        }
        header.push('\n');
        let mut out = MAGIC.to_vec();
        out.extend([1, 0]);
        out.extend(u16::try_from(header.len()).unwrap_or(0).to_le_bytes());
        out.extend(header.bytes());
        out.extend(body);
        out
    }

    #[test]
    fn f4_and_f8_matrices_read_back() {
        let values = [1.5f32, -2.0, 0.25, 8.0, 0.0, -0.5];
        let body: Vec<u8> = values.iter().flat_map(|v| v.to_le_bytes()).collect();
        let m = parse_matrix(&npy("<f4", "(2, 3)", &body), "t").unwrap_or_else(|e| panic!("{e}"));
        assert_eq!((m.rows, m.cols), (2, 3));
        assert_eq!(m.row(1), &[8.0, 0.0, -0.5]);
        let body: Vec<u8> = [3.0f64, 4.0].iter().flat_map(|v| v.to_le_bytes()).collect();
        let m = parse_matrix(&npy("<f8", "(1, 2)", &body), "t").unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(m.data, vec![3.0, 4.0]);
    }

    #[test]
    fn other_files_are_refused_with_the_reason() {
        let body = [0u8; 8];
        let cases = [
            (b"not numpy at all".to_vec(), "magic"),
            (npy("<i8", "(1, 1)", &body), "dtype"),
            (npy("<f4", "(2,)", &body), "2-D"),
            (npy("<f4", "(3, 1)", &body), "bytes of data"),
        ];
        for (bytes, want) in cases {
            let err = parse_matrix(&bytes, "t").map_or_else(|e| e.to_string(), |_| String::new());
            assert!(err.contains(want), "{err} lacks {want}");
        }
    }
}
