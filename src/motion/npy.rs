//! `.npy` arrays as plain data (through the `npyz` crate): the element types motion files
//! use (f64, f32, i64, i32, bool, unicode strings), C order.

use std::io;

use npyz::{DType, NpyFile, WriterBuilder};

/// The elements of an array.
#[derive(Debug, Clone, PartialEq)]
pub enum NpyData {
    /// `f8`.
    F64(Vec<f64>),
    /// `f4`.
    F32(Vec<f32>),
    /// `i8`.
    I64(Vec<i64>),
    /// `i4`.
    I32(Vec<i32>),
    /// `b1`.
    Bool(Vec<bool>),
    /// `U<width>` strings.
    Str {
        /// Width in code points.
        width: u64,
        /// The strings.
        values: Vec<String>,
    },
}

/// An n-dimensional array read from or written to `.npy`.
#[derive(Debug, Clone, PartialEq)]
pub struct NpyArray {
    /// The shape (C order).
    pub shape: Vec<u64>,
    /// The elements.
    pub data: NpyData,
}

fn bad(msg: String) -> io::Error {
    io::Error::new(io::ErrorKind::InvalidData, msg)
}

impl NpyArray {
    /// An f64 array of the given shape.
    pub fn f64(shape: Vec<u64>, values: Vec<f64>) -> Self {
        Self {
            shape,
            data: NpyData::F64(values),
        }
    }

    /// Parses `.npy` bytes.
    pub fn from_bytes(bytes: &[u8]) -> io::Result<Self> {
        let file = NpyFile::new(bytes)?;
        if file.order() != npyz::Order::C {
            return Err(bad("Fortran-order arrays are not supported".into()));
        }
        let shape = file.shape().to_vec();
        let descr = file.dtype().descr();
        let code = descr.trim_matches(|c| c == '\'');
        let body = code.get(1..).unwrap_or("");
        let data = match body {
            "f8" => NpyData::F64(file.into_vec()?),
            "f4" => NpyData::F32(file.into_vec()?),
            "i8" => NpyData::I64(file.into_vec()?),
            "i4" => NpyData::I32(file.into_vec()?),
            "b1" => NpyData::Bool(file.into_vec()?),
            s if s.starts_with('U') => {
                let width: u64 = s[1..]
                    .parse()
                    .map_err(|_| bad(format!("unsupported dtype {code}")))?;
                NpyData::Str {
                    width,
                    values: file.into_vec()?,
                }
            }
            _ => return Err(bad(format!("unsupported dtype {code}"))),
        };
        let arr = Self { shape, data };
        if arr.len() as u64 != arr.shape.iter().product::<u64>() {
            return Err(bad("element count does not match the shape".into()));
        }
        Ok(arr)
    }

    /// Number of elements.
    pub fn len(&self) -> usize {
        match &self.data {
            NpyData::F64(v) => v.len(),
            NpyData::F32(v) => v.len(),
            NpyData::I64(v) => v.len(),
            NpyData::I32(v) => v.len(),
            NpyData::Bool(v) => v.len(),
            NpyData::Str { values, .. } => values.len(),
        }
    }

    /// True when the array has no elements.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The elements as f64 (numeric arrays only).
    pub fn to_f64(&self) -> Option<Vec<f64>> {
        match &self.data {
            NpyData::F64(v) => Some(v.clone()),
            NpyData::F32(v) => Some(v.iter().map(|&x| x as f64).collect()),
            NpyData::I64(v) => Some(v.iter().map(|&x| x as f64).collect()),
            NpyData::I32(v) => Some(v.iter().map(|&x| x as f64).collect()),
            _ => None,
        }
    }

    /// The strings of a string array.
    pub fn strings(&self) -> Option<&[String]> {
        match &self.data {
            NpyData::Str { values, .. } => Some(values),
            _ => None,
        }
    }

    /// Serializes to `.npy` bytes (format 1.0, little endian).
    pub fn to_bytes(&self) -> io::Result<Vec<u8>> {
        let mut out = Vec::new();
        macro_rules! write_plain {
            ($t:ty, $descr:expr, $v:expr) => {{
                let mut w = npyz::WriteOptions::<$t>::new()
                    .dtype(DType::parse($descr)?)
                    .shape(&self.shape)
                    .writer(&mut out)
                    .begin_nd()?;
                w.extend($v.iter().copied())?;
                w.finish()?;
            }};
        }
        match &self.data {
            NpyData::F64(v) => write_plain!(f64, "'<f8'", v),
            NpyData::F32(v) => write_plain!(f32, "'<f4'", v),
            NpyData::I64(v) => write_plain!(i64, "'<i8'", v),
            NpyData::I32(v) => write_plain!(i32, "'<i4'", v),
            NpyData::Bool(v) => write_plain!(bool, "'|b1'", v),
            NpyData::Str { width, values } => {
                let dt = DType::parse(&format!("'<U{width}'"))?;
                let mut w = npyz::WriteOptions::<str>::new()
                    .dtype(dt)
                    .shape(&self.shape)
                    .writer(&mut out)
                    .begin_nd()?;
                for s in values {
                    w.push(s.as_str())?;
                }
                w.finish()?;
            }
        }
        Ok(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn arrays_round_trip() {
        let arrays = [
            NpyArray::f64(
                vec![2, 3],
                vec![0.1, -2.5, 3.0, f64::MIN_POSITIVE, 1e300, 7.0],
            ),
            NpyArray {
                shape: vec![1],
                data: NpyData::I64(vec![50]),
            },
            NpyArray {
                shape: vec![2],
                data: NpyData::Str {
                    width: 12,
                    values: vec!["left_knee".into(), "pelvis".into()],
                },
            },
        ];
        for a in arrays {
            let b = NpyArray::from_bytes(&a.to_bytes().unwrap()).unwrap();
            assert_eq!(a, b);
        }
        assert!(NpyArray::from_bytes(b"\x93NUMPY garbage").is_err());
    }
}
