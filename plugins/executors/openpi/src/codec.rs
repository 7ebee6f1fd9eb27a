//! openpi's msgpack-numpy codec (`openpi_client.msgpack_numpy`), byte for
//! byte.
//!
//! Plain msgpack, with two extensions carried as ordinary maps whose keys
//! are msgpack **bin** (not str):
//!
//! - an ndarray: `{b"__ndarray__": true, b"data": bin, b"dtype": str,
//!   b"shape": [ints]}`, `data` the C-order bytes, `dtype` numpy's
//!   `dtype.str` (`"<f4"`, `"|u1"`, ...);
//! - a numpy scalar: `{b"__npgeneric__": true, b"data": scalar, b"dtype": str}`,
//!   `data` the Python scalar (`obj.item()`: a float is a float64, an int the
//!   smallest msgpack int, a bool a bool). `np.float64` is a subclass of
//!   Python's float, so msgpack writes it as a plain float64 and never as a
//!   numpy scalar (checked against openpi-client 0.1.2).
//!
//! A map is read as an array or a scalar exactly when it holds the bin key,
//! as openpi's `object_hook` does; a str key `"__ndarray__"` is an ordinary
//! map. Dtypes of kind object, complex and void are refused, as openpi's
//! packer refuses them. Python writes every map in insertion order and so
//! does [`encode`], so equal values give equal bytes.
//!
//! ```
//! use pvla_openpi::codec::{NdArray, Value, decode, encode};
//! let obs = Value::map([("a", Value::NdArray(NdArray::from_f32(vec![3], &[0.0, 1.0, 2.0]).unwrap()))]);
//! let bytes = encode(&obs);
//! // openpi-client 0.1.2: packb({"a": np.arange(3, dtype=np.float32)})
//! assert_eq!(bytes[..4], [0x81, 0xa1, b'a', 0x84]);
//! assert_eq!(decode(&bytes).unwrap(), obs);
//! ```

use crate::OpenpiError;

const NDARRAY_KEY: &[u8] = b"__ndarray__";
const NPGENERIC_KEY: &[u8] = b"__npgeneric__";

/// The numpy dtypes the openpi protocol carries (little-endian where the
/// item has more than one byte, as numpy writes them on every machine
/// openpi runs on).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Dtype {
    /// `|u1`: images.
    U8,
    /// `<i4`.
    I32,
    /// `<i8`: Python ints in arrays.
    I64,
    /// `<f4`: states and actions.
    F32,
    /// `<f8`.
    F64,
    /// `|b1`.
    Bool,
}

impl Dtype {
    /// numpy's `dtype.str`.
    pub fn as_str(self) -> &'static str {
        match self {
            Dtype::U8 => "|u1",
            Dtype::I32 => "<i4",
            Dtype::I64 => "<i8",
            Dtype::F32 => "<f4",
            Dtype::F64 => "<f8",
            Dtype::Bool => "|b1",
        }
    }

    /// Bytes per item.
    pub fn item_size(self) -> usize {
        match self {
            Dtype::U8 | Dtype::Bool => 1,
            Dtype::I32 | Dtype::F32 => 4,
            Dtype::I64 | Dtype::F64 => 8,
        }
    }

    /// Read numpy's `dtype.str`; refuses what openpi refuses (object,
    /// complex, void) and what the protocol does not carry, naming it.
    pub fn parse(text: &str) -> Result<Dtype, OpenpiError> {
        let refuse = |why: &str| Err(OpenpiError::Codec(format!("dtype `{text}`: {why}")));
        let mut chars = text.chars();
        let (order, kind) = match (chars.next(), chars.next()) {
            (Some(o @ ('<' | '>' | '|' | '=')), Some(k)) => (o, k),
            _ => return refuse("not a numpy dtype string (byte order, kind, size)"),
        };
        match kind {
            'O' => return refuse("object arrays are refused (openpi's codec refuses them)"),
            'c' => return refuse("complex arrays are refused (openpi's codec refuses them)"),
            'V' => {
                return refuse("void/structured arrays are refused (openpi's codec refuses them)");
            }
            _ => {}
        }
        let dtype = match &text[1..] {
            "u1" => Dtype::U8,
            "b1" => Dtype::Bool,
            "i4" => Dtype::I32,
            "i8" => Dtype::I64,
            "f4" => Dtype::F32,
            "f8" => Dtype::F64,
            _ => return refuse("not one the openpi protocol carries (u1, i4, i8, f4, f8, b1)"),
        };
        let ok = match dtype.item_size() {
            1 => order == '|',
            _ => order == '<',
        };
        if !ok {
            return refuse(&format!(
                "byte order `{order}` is not supported (numpy writes `{}`)",
                dtype.as_str()
            ));
        }
        Ok(dtype)
    }
}

impl std::fmt::Display for Dtype {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// A numpy ndarray: dtype, shape and C-order bytes, checked to agree.
#[derive(Debug, Clone, PartialEq)]
pub struct NdArray {
    dtype: Dtype,
    shape: Vec<usize>,
    data: Vec<u8>,
}

impl NdArray {
    /// An array over `data`; its length must be the shape's item count
    /// times the item size (a 0-d array holds one item, an empty shape
    /// dimension none).
    pub fn new(dtype: Dtype, shape: Vec<usize>, data: Vec<u8>) -> Result<NdArray, OpenpiError> {
        let items = shape
            .iter()
            .try_fold(1usize, |n, &d| n.checked_mul(d))
            .ok_or_else(|| OpenpiError::Codec(format!("array shape {shape:?} overflows")))?;
        let want = items.checked_mul(dtype.item_size());
        if want != Some(data.len()) {
            return Err(OpenpiError::Codec(format!(
                "{dtype} array of shape {shape:?} needs {} bytes, has {}",
                items.saturating_mul(dtype.item_size()),
                data.len()
            )));
        }
        Ok(NdArray { dtype, shape, data })
    }

    pub fn from_u8(shape: Vec<usize>, data: Vec<u8>) -> Result<NdArray, OpenpiError> {
        NdArray::new(Dtype::U8, shape, data)
    }

    pub fn from_bool(shape: Vec<usize>, values: &[bool]) -> Result<NdArray, OpenpiError> {
        NdArray::new(
            Dtype::Bool,
            shape,
            values.iter().map(|&b| u8::from(b)).collect(),
        )
    }

    pub fn from_i32(shape: Vec<usize>, values: &[i32]) -> Result<NdArray, OpenpiError> {
        NdArray::new(Dtype::I32, shape, le_bytes(values, |v| v.to_le_bytes()))
    }

    pub fn from_i64(shape: Vec<usize>, values: &[i64]) -> Result<NdArray, OpenpiError> {
        NdArray::new(Dtype::I64, shape, le_bytes(values, |v| v.to_le_bytes()))
    }

    pub fn from_f32(shape: Vec<usize>, values: &[f32]) -> Result<NdArray, OpenpiError> {
        NdArray::new(Dtype::F32, shape, le_bytes(values, |v| v.to_le_bytes()))
    }

    pub fn from_f64(shape: Vec<usize>, values: &[f64]) -> Result<NdArray, OpenpiError> {
        NdArray::new(Dtype::F64, shape, le_bytes(values, |v| v.to_le_bytes()))
    }

    pub fn dtype(&self) -> Dtype {
        self.dtype
    }

    pub fn shape(&self) -> &[usize] {
        &self.shape
    }

    /// The C-order bytes.
    pub fn data(&self) -> &[u8] {
        &self.data
    }

    /// Every item as an f64, in C order (a bool is 0 or 1): what action
    /// chunks of either float dtype become.
    pub fn to_f64(&self) -> Vec<f64> {
        let n = self.dtype.item_size();
        self.data
            .chunks_exact(n)
            .map(|b| match self.dtype {
                Dtype::U8 => f64::from(b[0]),
                Dtype::Bool => f64::from(u8::from(b[0] != 0)),
                Dtype::I32 => f64::from(i32::from_le_bytes(b.try_into().expect("4 bytes"))),
                Dtype::I64 => i64::from_le_bytes(b.try_into().expect("8 bytes")) as f64,
                Dtype::F32 => f64::from(f32::from_le_bytes(b.try_into().expect("4 bytes"))),
                Dtype::F64 => f64::from_le_bytes(b.try_into().expect("8 bytes")),
            })
            .collect()
    }
}

fn le_bytes<T: Copy, const N: usize>(values: &[T], f: impl Fn(T) -> [u8; N]) -> Vec<u8> {
    values.iter().flat_map(|&v| f(v)).collect()
}

/// A numpy scalar (`np.float32(1.5)`, `np.int64(3)`, `np.bool_(True)`):
/// its dtype and the Python scalar `obj.item()` gives.
#[derive(Debug, Clone, PartialEq)]
pub struct NpScalar {
    dtype: Dtype,
    value: Box<Value>,
}

impl NpScalar {
    /// A scalar of `dtype` holding `value`, which must be of the dtype's
    /// Python kind: a bool for `b1`, an int for `u1`/`i4`/`i8`, a float
    /// (or an int, which Python accepts) for `f4`/`f8`.
    pub fn new(dtype: Dtype, value: Value) -> Result<NpScalar, OpenpiError> {
        let fits = matches!(
            (dtype, &value),
            (Dtype::Bool, Value::Bool(_))
                | (
                    Dtype::U8 | Dtype::I32 | Dtype::I64,
                    Value::Int(_) | Value::UInt(_)
                )
                | (
                    Dtype::F32 | Dtype::F64,
                    Value::Float(_) | Value::Int(_) | Value::UInt(_)
                )
        );
        if !fits {
            return Err(OpenpiError::Codec(format!(
                "a numpy {dtype} scalar cannot hold {value:?}"
            )));
        }
        Ok(NpScalar {
            dtype,
            value: Box::new(value),
        })
    }

    pub fn dtype(&self) -> Dtype {
        self.dtype
    }

    pub fn value(&self) -> &Value {
        &self.value
    }
}

/// A value of the wire format: msgpack's, plus numpy arrays and scalars.
#[derive(Debug, Clone, PartialEq)]
pub enum Value {
    Nil,
    Bool(bool),
    /// Any integer that fits an i64.
    Int(i64),
    /// An integer above `i64::MAX`.
    UInt(u64),
    /// msgpack float32 and float64 both read as this; written as float64,
    /// as Python writes its floats.
    Float(f64),
    Str(String),
    Bin(Vec<u8>),
    Array(Vec<Value>),
    /// Entries in order (Python dicts keep insertion order).
    Map(Vec<(Value, Value)>),
    NdArray(NdArray),
    Scalar(NpScalar),
}

impl Value {
    /// A map with str keys, in the order given.
    pub fn map<K: Into<String>>(entries: impl IntoIterator<Item = (K, Value)>) -> Value {
        Value::Map(
            entries
                .into_iter()
                .map(|(k, v)| (Value::Str(k.into()), v))
                .collect(),
        )
    }

    /// The value under str key `key` of a map.
    pub fn get(&self, key: &str) -> Option<&Value> {
        match self {
            Value::Map(entries) => entries.iter().find_map(|(k, v)| match k {
                Value::Str(s) if s == key => Some(v),
                _ => None,
            }),
            _ => None,
        }
    }

    /// What the value is, for error messages.
    pub fn kind(&self) -> &'static str {
        match self {
            Value::Nil => "nil",
            Value::Bool(_) => "a bool",
            Value::Int(_) | Value::UInt(_) => "an int",
            Value::Float(_) => "a float",
            Value::Str(_) => "a str",
            Value::Bin(_) => "bytes",
            Value::Array(_) => "a list",
            Value::Map(_) => "a dict",
            Value::NdArray(_) => "an ndarray",
            Value::Scalar(_) => "a numpy scalar",
        }
    }
}

/// Encode `value` as openpi's packer does.
pub fn encode(value: &Value) -> Vec<u8> {
    let mut out = Vec::new();
    write(&mut out, value);
    out
}

// Writing into a Vec cannot fail; rmp's writers return io results only
// because they take any writer.
const VEC_WRITE: &str = "writing msgpack into a Vec cannot fail";

fn write(out: &mut Vec<u8>, value: &Value) {
    use rmp::encode as w;
    match value {
        Value::Nil => w::write_nil(out).expect(VEC_WRITE),
        Value::Bool(b) => w::write_bool(out, *b).expect(VEC_WRITE),
        Value::Int(i) => {
            w::write_sint(out, *i).expect(VEC_WRITE);
        }
        Value::UInt(u) => {
            w::write_uint(out, *u).expect(VEC_WRITE);
        }
        Value::Float(f) => w::write_f64(out, *f).expect(VEC_WRITE),
        Value::Str(s) => w::write_str(out, s).expect(VEC_WRITE),
        Value::Bin(b) => w::write_bin(out, b).expect(VEC_WRITE),
        Value::Array(items) => {
            w::write_array_len(out, len32(items.len())).expect(VEC_WRITE);
            for item in items {
                write(out, item);
            }
        }
        Value::Map(entries) => {
            w::write_map_len(out, len32(entries.len())).expect(VEC_WRITE);
            for (k, v) in entries {
                write(out, k);
                write(out, v);
            }
        }
        Value::NdArray(a) => {
            w::write_map_len(out, 4).expect(VEC_WRITE);
            w::write_bin(out, NDARRAY_KEY).expect(VEC_WRITE);
            w::write_bool(out, true).expect(VEC_WRITE);
            w::write_bin(out, b"data").expect(VEC_WRITE);
            w::write_bin(out, &a.data).expect(VEC_WRITE);
            w::write_bin(out, b"dtype").expect(VEC_WRITE);
            w::write_str(out, a.dtype.as_str()).expect(VEC_WRITE);
            w::write_bin(out, b"shape").expect(VEC_WRITE);
            w::write_array_len(out, len32(a.shape.len())).expect(VEC_WRITE);
            for &d in &a.shape {
                w::write_uint(out, d as u64).expect(VEC_WRITE);
            }
        }
        Value::Scalar(s) => {
            w::write_map_len(out, 3).expect(VEC_WRITE);
            w::write_bin(out, NPGENERIC_KEY).expect(VEC_WRITE);
            w::write_bool(out, true).expect(VEC_WRITE);
            w::write_bin(out, b"data").expect(VEC_WRITE);
            write(out, &s.value);
            w::write_bin(out, b"dtype").expect(VEC_WRITE);
            w::write_str(out, s.dtype.as_str()).expect(VEC_WRITE);
        }
    }
}

/// msgpack lengths are 32-bit; nothing the protocol sends comes near.
fn len32(n: usize) -> u32 {
    u32::try_from(n).expect("msgpack containers hold at most 2^32 - 1 entries")
}

/// Containers nested deeper than this are refused (the protocol nests a
/// few levels; a hostile frame could otherwise exhaust the stack).
const MAX_DEPTH: usize = 256;

/// Decode one frame as openpi's `unpackb` does; trailing bytes, the
/// reserved byte 0xc1, msgpack extension types and malformed arrays are
/// errors naming what was wrong and where (`$.key[index]`).
pub fn decode(bytes: &[u8]) -> Result<Value, OpenpiError> {
    let mut reader = Reader { bytes, pos: 0 };
    let value = reader.value(0, "$")?;
    if reader.pos != bytes.len() {
        return Err(OpenpiError::Codec(format!(
            "{} bytes after the message's end",
            bytes.len() - reader.pos
        )));
    }
    Ok(value)
}

struct Reader<'a> {
    bytes: &'a [u8],
    pos: usize,
}

impl<'a> Reader<'a> {
    fn take(&mut self, n: usize, at: &str) -> Result<&'a [u8], OpenpiError> {
        let end = self.pos.checked_add(n).filter(|&e| e <= self.bytes.len());
        let Some(end) = end else {
            return Err(OpenpiError::Codec(format!(
                "{at}: the message ends inside a value (needs {n} more bytes at offset {}, has {})",
                self.pos,
                self.bytes.len() - self.pos
            )));
        };
        let out = &self.bytes[self.pos..end];
        self.pos = end;
        Ok(out)
    }

    fn array<const N: usize>(&mut self, at: &str) -> Result<[u8; N], OpenpiError> {
        Ok(self.take(N, at)?.try_into().expect("took N bytes"))
    }

    fn len(&mut self, size: usize, at: &str) -> Result<usize, OpenpiError> {
        Ok(match size {
            1 => usize::from(self.array::<1>(at)?[0]),
            2 => usize::from(u16::from_be_bytes(self.array(at)?)),
            _ => u32::from_be_bytes(self.array(at)?) as usize,
        })
    }

    fn value(&mut self, depth: usize, at: &str) -> Result<Value, OpenpiError> {
        if depth > MAX_DEPTH {
            return Err(OpenpiError::Codec(format!(
                "{at}: containers nested deeper than {MAX_DEPTH}"
            )));
        }
        let marker = self.array::<1>(at)?[0];
        Ok(match marker {
            0x00..=0x7f => Value::Int(i64::from(marker)),
            0xe0..=0xff => Value::Int(i64::from(marker as i8)),
            0x80..=0x8f => self.map(usize::from(marker & 0x0f), depth, at)?,
            0x90..=0x9f => self.list(usize::from(marker & 0x0f), depth, at)?,
            0xa0..=0xbf => self.str(usize::from(marker & 0x1f), at)?,
            0xc0 => Value::Nil,
            0xc2 => Value::Bool(false),
            0xc3 => Value::Bool(true),
            0xc4..=0xc6 => {
                let n = self.len(1 << (marker - 0xc4), at)?;
                Value::Bin(self.take(n, at)?.to_vec())
            }
            0xca => Value::Float(f64::from(f32::from_be_bytes(self.array(at)?))),
            0xcb => Value::Float(f64::from_be_bytes(self.array(at)?)),
            0xcc => Value::Int(i64::from(self.array::<1>(at)?[0])),
            0xcd => Value::Int(i64::from(u16::from_be_bytes(self.array(at)?))),
            0xce => Value::Int(i64::from(u32::from_be_bytes(self.array(at)?))),
            0xcf => {
                let v = u64::from_be_bytes(self.array(at)?);
                i64::try_from(v).map_or(Value::UInt(v), Value::Int)
            }
            0xd0 => Value::Int(i64::from(self.array::<1>(at)?[0] as i8)),
            0xd1 => Value::Int(i64::from(i16::from_be_bytes(self.array(at)?))),
            0xd2 => Value::Int(i64::from(i32::from_be_bytes(self.array(at)?))),
            0xd3 => Value::Int(i64::from_be_bytes(self.array(at)?)),
            0xd9..=0xdb => {
                let n = self.len(1 << (marker - 0xd9), at)?;
                self.str(n, at)?
            }
            0xdc | 0xdd => {
                let n = self.len(2 << (marker - 0xdc), at)?;
                self.list(n, depth, at)?
            }
            0xde | 0xdf => {
                let n = self.len(2 << (marker - 0xde), at)?;
                self.map(n, depth, at)?
            }
            0xc7..=0xc9 | 0xd4..=0xd8 => {
                return Err(OpenpiError::Codec(format!(
                    "{at}: msgpack extension types (marker 0x{marker:02x}) are not part of the openpi protocol"
                )));
            }
            0xc1 => {
                return Err(OpenpiError::Codec(format!(
                    "{at}: byte 0xc1 at offset {} is never used by msgpack",
                    self.pos - 1
                )));
            }
        })
    }

    fn str(&mut self, n: usize, at: &str) -> Result<Value, OpenpiError> {
        let bytes = self.take(n, at)?;
        std::str::from_utf8(bytes)
            .map(|s| Value::Str(s.to_string()))
            .map_err(|e| OpenpiError::Codec(format!("{at}: a str that is not UTF-8 ({e})")))
    }

    fn list(&mut self, n: usize, depth: usize, at: &str) -> Result<Value, OpenpiError> {
        // Every item takes a byte at least: a length past the message's end
        // is caught before anything is allocated for it.
        let mut items = Vec::with_capacity(n.min(self.bytes.len() - self.pos));
        for i in 0..n {
            items.push(self.value(depth + 1, &format!("{at}[{i}]"))?);
        }
        Ok(Value::Array(items))
    }

    fn map(&mut self, n: usize, depth: usize, at: &str) -> Result<Value, OpenpiError> {
        let mut entries = Vec::with_capacity(n.min(self.bytes.len() - self.pos));
        for _ in 0..n {
            let key = self.value(depth + 1, at)?;
            let key_at = match &key {
                Value::Str(s) => format!("{at}.{s}"),
                Value::Bin(b) => format!("{at}.b{:?}", String::from_utf8_lossy(b)),
                other => format!("{at}.{other:?}"),
            };
            let value = self.value(depth + 1, &key_at)?;
            entries.push((key, value));
        }
        // openpi's object_hook: the bin key makes the map an array or a
        // scalar, whatever its value.
        let has = |key: &[u8]| {
            entries
                .iter()
                .any(|(k, _)| matches!(k, Value::Bin(b) if b == key))
        };
        Ok(if has(NDARRAY_KEY) {
            Value::NdArray(ndarray(entries, at)?)
        } else if has(NPGENERIC_KEY) {
            Value::Scalar(scalar(entries, at)?)
        } else {
            Value::Map(entries)
        })
    }
}

/// The bin-keyed entry `key` of an array or scalar map.
fn field(entries: &mut [(Value, Value)], key: &[u8]) -> Option<Value> {
    entries.iter_mut().find_map(|(k, v)| match k {
        Value::Bin(b) if b == key => Some(std::mem::replace(v, Value::Nil)),
        _ => None,
    })
}

fn dtype_field(entries: &mut [(Value, Value)], at: &str, what: &str) -> Result<Dtype, OpenpiError> {
    match field(entries, b"dtype") {
        Some(Value::Str(text)) => Dtype::parse(&text)
            .map_err(|e| OpenpiError::Codec(format!("{at}: {what}: {}", inner(e)))),
        Some(other) => Err(OpenpiError::Codec(format!(
            "{at}: {what}: dtype must be a str, got {}",
            other.kind()
        ))),
        None => Err(OpenpiError::Codec(format!(
            "{at}: {what} without b\"dtype\""
        ))),
    }
}

/// The message of a codec error, to be put in context.
fn inner(e: OpenpiError) -> String {
    match e {
        OpenpiError::Codec(m) => m,
        other => other.to_string(),
    }
}

fn ndarray(mut entries: Vec<(Value, Value)>, at: &str) -> Result<NdArray, OpenpiError> {
    let bad = |m: String| OpenpiError::Codec(format!("{at}: ndarray {m}"));
    let dtype = dtype_field(&mut entries, at, "ndarray")?;
    let data = match field(&mut entries, b"data") {
        Some(Value::Bin(b)) => b,
        Some(other) => return Err(bad(format!("data must be bytes, got {}", other.kind()))),
        None => return Err(bad("without b\"data\"".into())),
    };
    let shape = match field(&mut entries, b"shape") {
        Some(Value::Array(dims)) => dims
            .iter()
            .map(|d| {
                match d {
                    Value::Int(v) => usize::try_from(*v).ok(),
                    _ => None,
                }
                .ok_or_else(|| bad(format!("shape holds {d:?}, not a size")))
            })
            .collect::<Result<Vec<_>, _>>()?,
        Some(other) => {
            return Err(bad(format!(
                "shape must be a list of ints, got {}",
                other.kind()
            )));
        }
        None => return Err(bad("without b\"shape\"".into())),
    };
    NdArray::new(dtype, shape, data).map_err(|e| bad(inner(e)))
}

fn scalar(mut entries: Vec<(Value, Value)>, at: &str) -> Result<NpScalar, OpenpiError> {
    let dtype = dtype_field(&mut entries, at, "numpy scalar")?;
    let value = field(&mut entries, b"data")
        .ok_or_else(|| OpenpiError::Codec(format!("{at}: numpy scalar without b\"data\"")))?;
    NpScalar::new(dtype, value).map_err(|e| OpenpiError::Codec(format!("{at}: {}", inner(e))))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn hex(bytes: &[u8]) -> String {
        bytes.iter().map(|b| format!("{b:02x}")).collect()
    }

    #[test]
    fn the_documented_vector_is_reproduced() {
        let v = Value::map([(
            "a",
            Value::NdArray(NdArray::from_f32(vec![3], &[0.0, 1.0, 2.0]).unwrap()),
        )]);
        assert_eq!(
            hex(&encode(&v)),
            "81a16184c40b5f5f6e6461727261795f5fc3c40464617461c40c000000000000803f00000040c4056474797065a33c6634c40573686170659103"
        );
    }

    #[test]
    fn a_str_ndarray_key_is_an_ordinary_map() {
        // {"__ndarray__": True, "data": b"", "dtype": "<f4", "shape": [0]} with str keys.
        let mut bytes = vec![0x84];
        for (k, v) in [
            ("__ndarray__", vec![0xc3]),
            ("data", vec![0xc4, 0x00]),
            ("dtype", vec![0xa3, b'<', b'f', b'4']),
            ("shape", vec![0x91, 0x00]),
        ] {
            rmp::encode::write_str(&mut bytes, k).unwrap();
            bytes.extend(v);
        }
        let v = decode(&bytes).unwrap();
        assert!(matches!(v, Value::Map(ref m) if m.len() == 4), "{v:?}");
        assert_eq!(v.get("__ndarray__"), Some(&Value::Bool(true)));
    }

    #[test]
    fn refused_dtypes_and_bad_arrays_are_named() {
        for (dtype, want) in [
            ("|O", "object"),
            ("<c8", "complex"),
            ("|V8", "void"),
            (">f4", "byte order"),
            ("<f2", "not one the openpi protocol carries"),
            ("f4", "not a numpy dtype"),
        ] {
            let e = Dtype::parse(dtype).unwrap_err().to_string();
            assert!(e.contains(dtype) && e.contains(want), "{dtype}: {e}");
        }
        let e = NdArray::from_u8(vec![2, 3], vec![0; 5])
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("[2, 3]") && e.contains("6") && e.contains("5"),
            "{e}"
        );
        let e = decode(&[0x91, 0xc1]).unwrap_err().to_string();
        assert!(e.contains("$[0]") && e.contains("0xc1"), "{e}");
        let e = decode(&[0x92, 0xc0]).unwrap_err().to_string();
        assert!(e.contains("ends inside"), "{e}");
        let e = decode(&[0xc0, 0xc0]).unwrap_err().to_string();
        assert!(e.contains("1 bytes after"), "{e}");
        let e = decode(&[0xd4, 0x01, 0x00]).unwrap_err().to_string();
        assert!(e.contains("extension types (marker 0xd4)"), "{e}");
    }

    #[test]
    fn zero_d_and_empty_arrays_round_trip() {
        for a in [
            NdArray::from_f64(vec![], &[2.5]).unwrap(),
            NdArray::from_f32(vec![0, 8], &[]).unwrap(),
            NdArray::from_bool(vec![2], &[true, false]).unwrap(),
            NdArray::from_i64(vec![1, 2], &[-1, i64::MAX]).unwrap(),
            NdArray::from_i32(vec![2], &[i32::MIN, 7]).unwrap(),
        ] {
            let v = Value::NdArray(a.clone());
            assert_eq!(decode(&encode(&v)).unwrap(), v);
        }
        assert_eq!(
            NdArray::from_f64(vec![], &[2.5]).unwrap().to_f64(),
            vec![2.5]
        );
    }
}
