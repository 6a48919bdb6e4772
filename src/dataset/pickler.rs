//! A pickle writer for the values [`super::pickle`] reads: protocol 4, the opcodes CPython's own
//! pickler emits for the same objects (no frames, no memo: nothing is shared), so Python unpickles
//! the result into the named classes.
//!
//! - an [`Object`] is written as CPython writes an instance of a plain class or a dataclass:
//!   the class (`STACK_GLOBAL`), its constructor arguments, `NEWOBJ`, then its state and `BUILD`;
//! - an [`NdArray`] as numpy's own `ndarray.__reduce__` gives it:
//!   `numpy.core.multiarray._reconstruct(numpy.ndarray, (0,), b'b')` and the state
//!   `(1, shape, dtype, False, data)`, the dtype as `numpy.dtype('f8', False, True)` with state
//!   `(3, '<', None, None, None, -1, -1, 0)`. The `numpy.core` path loads under numpy 1.x (PerAct2's
//!   environment) and numpy 2 (which maps it to `numpy._core`).

use super::pickle::{Kind, NdArray, Object, Value};

/// Why a value cannot be written.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("cannot pickle {0}")]
pub struct PickleWriteError(pub String);

/// The value as a protocol-4 pickle.
pub fn dump(value: &Value) -> Result<Vec<u8>, PickleWriteError> {
    let mut out = vec![0x80, 4];
    write(&mut out, value, 0)?;
    out.push(b'.');
    Ok(out)
}

/// Nesting deeper than this is refused (the reader's own bound).
const MAX_DEPTH: usize = 200;

fn string(out: &mut Vec<u8>, s: &str) {
    let b = s.as_bytes();
    if b.len() < 256 {
        out.push(0x8c); // SHORT_BINUNICODE
        out.push(b.len() as u8);
    } else {
        out.push(b'X'); // BINUNICODE
        out.extend_from_slice(&(b.len() as u32).to_le_bytes());
    }
    out.extend_from_slice(b);
}

fn bytes(out: &mut Vec<u8>, b: &[u8]) -> Result<(), PickleWriteError> {
    if b.len() < 256 {
        out.push(b'C'); // SHORT_BINBYTES
        out.push(b.len() as u8);
    } else {
        let n = u32::try_from(b.len())
            .map_err(|_| PickleWriteError(format!("{} bytes in one object", b.len())))?;
        out.push(b'B'); // BINBYTES
        out.extend_from_slice(&n.to_le_bytes());
    }
    out.extend_from_slice(b);
    Ok(())
}

fn int(out: &mut Vec<u8>, v: i64) {
    if (0..256).contains(&v) {
        out.push(b'K'); // BININT1
        out.push(v as u8);
    } else if let Ok(v) = i32::try_from(v) {
        out.push(b'J'); // BININT
        out.extend_from_slice(&v.to_le_bytes());
    } else {
        out.push(0x8a); // LONG1: little-endian two's complement
        out.push(8);
        out.extend_from_slice(&v.to_le_bytes());
    }
}

fn global(out: &mut Vec<u8>, path: &str) -> Result<(), PickleWriteError> {
    let (module, name) = path
        .rsplit_once('.')
        .ok_or_else(|| PickleWriteError(format!("class {path:?}: not module.Name")))?;
    string(out, module);
    string(out, name);
    out.push(0x93); // STACK_GLOBAL
    Ok(())
}

fn tuple(out: &mut Vec<u8>, items: &[Value], depth: usize) -> Result<(), PickleWriteError> {
    match items.len() {
        0 => out.push(b')'),
        n @ 1..=3 => {
            for v in items {
                write(out, v, depth + 1)?;
            }
            out.push([0x85, 0x86, 0x87][n - 1]); // TUPLE1..3
        }
        _ => {
            out.push(b'(');
            for v in items {
                write(out, v, depth + 1)?;
            }
            out.push(b't');
        }
    }
    Ok(())
}

fn array(out: &mut Vec<u8>, a: &NdArray) -> Result<(), PickleWriteError> {
    let n: usize = a.shape.iter().product();
    if n * a.dtype.size != a.data.len() {
        return Err(PickleWriteError(format!(
            "an array of shape {:?} with {} bytes of {}-byte elements",
            a.shape,
            a.data.len(),
            a.dtype.size
        )));
    }
    let code = match a.dtype.kind {
        Kind::Float => 'f',
        Kind::Int => 'i',
        Kind::Uint => 'u',
        Kind::Bool => 'b',
    };
    global(out, "numpy.core.multiarray._reconstruct")?;
    global(out, "numpy.ndarray")?;
    int(out, 0);
    out.push(0x85);
    bytes(out, b"b")?;
    out.push(0x87);
    out.push(b'R'); // REDUCE
    out.push(b'(');
    int(out, 1);
    let dims = a
        .shape
        .iter()
        .map(|&d| i64::try_from(d).map(Value::Int))
        .collect::<Result<Vec<_>, _>>()
        .map_err(|_| PickleWriteError(format!("an array of shape {:?}", a.shape)))?;
    tuple(out, &dims, 0)?;
    global(out, "numpy.dtype")?;
    string(out, &format!("{code}{}", a.dtype.size));
    out.push(0x89); // NEWFALSE
    out.push(0x88); // NEWTRUE
    out.push(0x87);
    out.push(b'R');
    out.push(b'(');
    int(out, 3);
    let order = if a.dtype.size == 1 {
        "|"
    } else if a.dtype.little_endian {
        "<"
    } else {
        ">"
    };
    string(out, order);
    for _ in 0..3 {
        out.push(b'N');
    }
    int(out, -1);
    int(out, -1);
    int(out, 0);
    out.push(b't');
    out.push(b'b'); // BUILD the dtype
    out.push(0x89); // not Fortran order
    bytes(out, &a.data)?;
    out.push(b't');
    out.push(b'b'); // BUILD the array
    Ok(())
}

fn object(out: &mut Vec<u8>, o: &Object, depth: usize) -> Result<(), PickleWriteError> {
    global(out, &o.class)?;
    tuple(out, &o.args, depth)?;
    out.push(0x81); // NEWOBJ
    if let Some(state) = &o.state {
        write(out, state, depth + 1)?;
        out.push(b'b'); // BUILD
    }
    Ok(())
}

fn write(out: &mut Vec<u8>, value: &Value, depth: usize) -> Result<(), PickleWriteError> {
    if depth > MAX_DEPTH {
        return Err(PickleWriteError(format!(
            "values nested deeper than {MAX_DEPTH}"
        )));
    }
    match value {
        Value::None => out.push(b'N'),
        Value::Bool(true) => out.push(0x88),
        Value::Bool(false) => out.push(0x89),
        Value::Int(v) => int(out, *v),
        Value::Float(v) => {
            out.push(b'G'); // BINFLOAT, big-endian
            out.extend_from_slice(&v.to_be_bytes());
        }
        Value::Str(s) => string(out, s),
        Value::Bytes(b) => bytes(out, b)?,
        Value::List(items) => {
            out.push(b']');
            if !items.is_empty() {
                out.push(b'(');
                for v in items {
                    write(out, v, depth + 1)?;
                }
                out.push(b'e'); // APPENDS
            }
        }
        Value::Tuple(items) => tuple(out, items, depth)?,
        Value::Dict(items) => {
            out.push(b'}');
            if !items.is_empty() {
                out.push(b'(');
                for (k, v) in items {
                    write(out, k, depth + 1)?;
                    write(out, v, depth + 1)?;
                }
                out.push(b'u'); // SETITEMS
            }
        }
        Value::Set(items) => {
            out.push(0x8f); // EMPTY_SET
            if !items.is_empty() {
                out.push(b'(');
                for v in items {
                    write(out, v, depth + 1)?;
                }
                out.push(0x90); // ADDITEMS
            }
        }
        Value::Array(a) => array(out, a)?,
        Value::Object(o) => object(out, o, depth)?,
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;
    use crate::dataset::pickle::load;

    fn f8(shape: Vec<usize>, values: &[f64]) -> Value {
        Value::Array(NdArray::f8(shape, values))
    }

    /// What the reader reads back, without the byte ranges it records.
    fn plain(v: Value) -> Value {
        match v {
            Value::Array(mut a) => {
                a.source = None;
                Value::Array(a)
            }
            Value::List(x) => Value::List(x.into_iter().map(plain).collect()),
            Value::Tuple(x) => Value::Tuple(x.into_iter().map(plain).collect()),
            Value::Set(x) => Value::Set(x.into_iter().map(plain).collect()),
            Value::Dict(x) => {
                Value::Dict(x.into_iter().map(|(k, v)| (plain(k), plain(v))).collect())
            }
            Value::Object(mut o) => {
                o.args = o.args.into_iter().map(plain).collect();
                o.state = o.state.map(|s| Box::new(plain(*s)));
                Value::Object(o)
            }
            other => other,
        }
    }

    #[test]
    fn every_kind_of_value_reads_back_as_written() {
        let long = "x".repeat(300);
        let big: Vec<f64> = (0..40).map(|i| i as f64 * 0.25 - 3.0).collect();
        let value = Value::Object(Object {
            class: "rlbench.demo.Demo".into(),
            args: vec![],
            state: Some(Box::new(Value::Dict(vec![
                (Value::Str("none".into()), Value::None),
                (
                    Value::Str("flags".into()),
                    Value::List(vec![Value::Bool(true), Value::Bool(false)]),
                ),
                (
                    Value::Str("ints".into()),
                    Value::Tuple(vec![
                        Value::Int(0),
                        Value::Int(255),
                        Value::Int(256),
                        Value::Int(-1),
                        Value::Int(i64::from(i32::MAX) + 1),
                        Value::Int(i64::MIN),
                    ]),
                ),
                (Value::Str("float".into()), Value::Float(-0.1)),
                (Value::Str(long.clone()), Value::Str(long)),
                (Value::Str("bytes".into()), Value::Bytes(vec![7; 300])),
                (Value::Str("vector".into()), f8(vec![7], &big[..7])),
                (Value::Str("matrix".into()), f8(vec![4, 10], &big)),
                (Value::Str("cube".into()), f8(vec![2, 2, 5, 2], &big)),
                (Value::Str("scalar".into()), f8(vec![], &[1.5])),
                (Value::Str("empty".into()), f8(vec![0], &[])),
                (
                    Value::Str("pair".into()),
                    Value::Tuple(vec![Value::Int(1), Value::Str("a".into())]),
                ),
                (Value::Str("dict".into()), Value::Dict(vec![])),
            ]))),
        });
        let bytes = dump(&value).unwrap();
        let back = load(&bytes, &["rlbench.demo.Demo"]).unwrap();
        assert_eq!(plain(back), value);
    }

    #[test]
    fn an_array_whose_bytes_do_not_fit_its_shape_is_refused() {
        let mut a = f8(vec![3], &[1.0, 2.0, 3.0]);
        if let Value::Array(x) = &mut a {
            x.data.pop();
        }
        assert!(dump(&a).unwrap_err().to_string().contains("shape [3]"));
    }
}
