//! openpi's wire format. Every websocket binary frame is one msgpack value; numpy arrays travel
//! as openpi-client's `msgpack_numpy` packs them, a map
//! `{b"__ndarray__": true, b"data": <bytes>, b"dtype": "<f4", b"shape": [..]}` (binary keys,
//! raw little-endian data in C order), numpy scalars as
//! `{b"__npgeneric__": true, b"data": <value>, b"dtype": ..}`. A text frame is an error.

use rmpv::Value;

/// A numpy array as it arrived: dtype string (`"|u1"`, `"<f4"`, `"<f8"`, ...), shape and raw
/// bytes.
#[derive(Clone, Debug, PartialEq)]
pub struct NdArray<'a> {
    /// numpy's `dtype.str`.
    pub dtype: &'a str,
    /// Dimensions.
    pub shape: Vec<usize>,
    /// `shape.product() * itemsize` bytes.
    pub data: &'a [u8],
}

/// The element types a request may use.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Element {
    /// `uint8` (images).
    U8,
    /// `float32` or `float64`, either byte order.
    Float {
        /// Bytes per element (4 or 8).
        size: usize,
        /// Big-endian.
        big: bool,
    },
}

impl NdArray<'_> {
    /// The element type, or `None` for any other dtype.
    pub fn element(&self) -> Option<Element> {
        let big = match self.dtype.as_bytes().first() {
            Some(b'<' | b'=' | b'|') => false,
            Some(b'>') => true,
            _ => return None,
        };
        match &self.dtype[1..] {
            "u1" => Some(Element::U8),
            "f4" => Some(Element::Float { size: 4, big }),
            "f8" => Some(Element::Float { size: 8, big }),
            _ => None,
        }
    }

    /// The values as f64 (floats of either width or bytes); `None` for other dtypes.
    pub fn to_f64(&self) -> Option<Vec<f64>> {
        Some(match self.element()? {
            Element::U8 => self.data.iter().map(|&b| b as f64).collect(),
            Element::Float { size: 4, big } => self
                .data
                .chunks_exact(4)
                .map(|c| {
                    let b = [c[0], c[1], c[2], c[3]];
                    (if big { f32::from_be_bytes(b) } else { f32::from_le_bytes(b) }) as f64
                })
                .collect(),
            Element::Float { big, .. } => self
                .data
                .chunks_exact(8)
                .map(|c| {
                    let b: [u8; 8] = c.try_into().expect("8 bytes");
                    if big {
                        f64::from_be_bytes(b)
                    } else {
                        f64::from_le_bytes(b)
                    }
                })
                .collect(),
        })
    }
}

fn key_is(k: &Value, name: &str) -> bool {
    match k {
        Value::Binary(b) => b == name.as_bytes(),
        Value::String(s) => s.as_str() == Some(name),
        _ => false,
    }
}

fn get<'a>(map: &'a [(Value, Value)], name: &str) -> Option<&'a Value> {
    map.iter().find(|(k, _)| key_is(k, name)).map(|(_, v)| v)
}

/// Whether `v` is a packed numpy array.
pub fn is_ndarray(v: &Value) -> bool {
    v.as_map().is_some_and(|m| get(m, "__ndarray__").is_some())
}

/// The packed numpy array `v`; an error (without the key, which the caller names) if it is not
/// one or its fields disagree.
pub fn ndarray(v: &Value) -> Result<NdArray<'_>, String> {
    let map = v.as_map().filter(|_| is_ndarray(v)).ok_or_else(|| {
        format!("expected a numpy array (msgpack_numpy's __ndarray__ map), got {}", kind(v))
    })?;
    let dtype = get(map, "dtype").and_then(Value::as_str).ok_or("a numpy array without dtype")?;
    let shape = get(map, "shape")
        .and_then(Value::as_array)
        .and_then(|s| s.iter().map(|d| d.as_u64().map(|d| d as usize)).collect::<Option<Vec<_>>>())
        .ok_or("a numpy array without a shape of integers")?;
    let data = get(map, "data").and_then(Value::as_slice).ok_or("a numpy array without data")?;
    let a = NdArray { dtype, shape, data };
    let size = match a.element() {
        Some(Element::U8) => 1,
        Some(Element::Float { size, .. }) => size,
        None => return Ok(a),
    };
    let expected = a.shape.iter().product::<usize>() * size;
    if data.len() != expected {
        return Err(format!(
            "a numpy array of shape {:?} and dtype {dtype} holds {} bytes, expected {expected}",
            a.shape,
            data.len()
        ));
    }
    Ok(a)
}

/// A scalar: a msgpack bool or number, or a packed numpy scalar (`np.bool_`, `np.int64`, ...).
pub fn scalar(v: &Value) -> Option<&Value> {
    match v {
        Value::Map(m) if get(m, "__npgeneric__").is_some() => get(m, "data"),
        Value::Boolean(_) | Value::Integer(_) | Value::F32(_) | Value::F64(_) => Some(v),
        _ => None,
    }
}

/// A short name of a value's type for error messages.
pub fn kind(v: &Value) -> &'static str {
    match v {
        Value::Nil => "None",
        Value::Boolean(_) => "a bool",
        Value::Integer(_) | Value::F32(_) | Value::F64(_) => "a number",
        Value::String(_) => "a string",
        Value::Binary(_) => "bytes",
        Value::Array(_) => "a list",
        Value::Map(_) if is_ndarray(v) => "a numpy array",
        Value::Map(_) => "a dict",
        Value::Ext(..) => "a msgpack extension",
    }
}

/// Decodes one frame into its top-level map with string keys.
pub fn decode_map(frame: &[u8]) -> Result<Vec<(String, Value)>, String> {
    let mut rest = frame;
    let v = rmpv::decode::read_value(&mut rest)
        .map_err(|e| format!("not a msgpack value ({} bytes): {e}", frame.len()))?;
    if !rest.is_empty() {
        return Err(format!("{} bytes left after the msgpack value", rest.len()));
    }
    let Value::Map(entries) = v else {
        return Err(format!("expected a dict of observations, got {}", kind(&v)));
    };
    entries
        .into_iter()
        .map(|(k, v)| match k {
            Value::String(s) if s.as_str().is_some() => {
                Ok((s.into_str().expect("utf-8 checked"), v))
            }
            other => Err(format!("dict keys must be strings, got {}", kind(&other))),
        })
        .collect()
}

/// A numpy array of numpy's `dtype` string (`"<f4"`, `"|u1"`, ...), `shape` and raw `data`, as
/// `msgpack_numpy` packs it.
pub fn pack_ndarray(dtype: &str, shape: &[usize], data: Vec<u8>) -> Value {
    Value::Map(vec![
        (Value::Binary(b"__ndarray__".to_vec()), Value::Boolean(true)),
        (Value::Binary(b"data".to_vec()), Value::Binary(data)),
        (Value::Binary(b"dtype".to_vec()), Value::from(dtype)),
        (
            Value::Binary(b"shape".to_vec()),
            Value::Array(shape.iter().map(|&d| Value::from(d as u64)).collect()),
        ),
    ])
}

/// `values` as a float32 numpy array of `shape`.
pub fn ndarray_f32(shape: &[usize], values: &[f32]) -> Value {
    debug_assert_eq!(shape.iter().product::<usize>(), values.len());
    pack_ndarray("<f4", shape, values.iter().flat_map(|v| v.to_le_bytes()).collect())
}

/// A map with string keys.
pub fn map(entries: Vec<(&str, Value)>) -> Value {
    Value::Map(entries.into_iter().map(|(k, v)| (Value::from(k), v)).collect())
}

/// A JSON value as msgpack (objects become maps with string keys).
pub fn from_json(j: &serde_json::Value) -> Value {
    use serde_json::Value as J;
    match j {
        J::Null => Value::Nil,
        J::Bool(b) => Value::Boolean(*b),
        J::Number(n) => match (n.as_u64(), n.as_i64()) {
            (Some(u), _) => Value::from(u),
            (None, Some(i)) => Value::from(i),
            _ => Value::F64(n.as_f64().unwrap_or(f64::NAN)),
        },
        J::String(s) => Value::from(s.as_str()),
        J::Array(a) => Value::Array(a.iter().map(from_json).collect()),
        J::Object(o) => {
            Value::Map(o.iter().map(|(k, v)| (Value::from(k.as_str()), from_json(v))).collect())
        }
    }
}

/// The msgpack bytes of `v`.
pub fn encode(v: &Value) -> Vec<u8> {
    let mut out = Vec::new();
    rmpv::encode::write_value(&mut out, v).expect("writing to a Vec cannot fail");
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    /// What `msgpack_numpy.packb(np.arange(6, dtype=np.float32).reshape(2, 3))` writes.
    fn numpy_f32_2x3() -> Value {
        ndarray_f32(&[2, 3], &[0.0, 1.0, 2.0, 3.0, 4.0, 5.0])
    }

    #[test]
    fn arrays_round_trip_through_msgpack_bytes() {
        let frame = encode(&map(vec![("a", numpy_f32_2x3()), ("flag", Value::Boolean(true))]));
        let m = decode_map(&frame).unwrap();
        assert_eq!(m[0].0, "a");
        let a = ndarray(&m[0].1).unwrap();
        assert_eq!((a.dtype, a.shape.clone()), ("<f4", vec![2, 3]));
        assert_eq!(a.to_f64().unwrap(), [0.0, 1.0, 2.0, 3.0, 4.0, 5.0]);
        assert_eq!(scalar(&m[1].1), Some(&Value::Boolean(true)));
    }

    #[test]
    fn float64_and_big_endian_and_bytes_decode() {
        let bytes: Vec<u8> = [1.5f64, -2.0].iter().flat_map(|v| v.to_be_bytes()).collect();
        let v = pack_ndarray(">f8", &[2], bytes);
        assert_eq!(ndarray(&v).unwrap().to_f64().unwrap(), [1.5, -2.0]);
        let v = pack_ndarray("|u1", &[3], vec![0, 7, 255]);
        assert_eq!(ndarray(&v).unwrap().to_f64().unwrap(), [0.0, 7.0, 255.0]);
        assert_eq!(ndarray(&pack_ndarray("<i8", &[1], vec![0; 8])).unwrap().element(), None);
    }

    #[test]
    fn malformed_frames_and_arrays_are_refused_by_name() {
        assert!(decode_map(b"\x85\xa1").unwrap_err().contains("not a msgpack value (2 bytes)"));
        assert!(decode_map(&encode(&Value::from(3))).unwrap_err().contains("got a number"));
        let two = [encode(&map(vec![])), vec![0x90]].concat();
        assert!(decode_map(&two).unwrap_err().contains("1 bytes left"));
        let int_key = encode(&Value::Map(vec![(Value::from(1), Value::Nil)]));
        assert!(decode_map(&int_key).unwrap_err().contains("keys must be strings"));
        let Value::Map(mut m) = numpy_f32_2x3() else { unreachable!() };
        m[1].1 = Value::Binary(vec![0; 20]);
        let e = ndarray(&Value::Map(m)).unwrap_err();
        assert!(e.contains("[2, 3]") && e.contains("20 bytes, expected 24"), "{e}");
        assert!(ndarray(&Value::from("x")).unwrap_err().contains("got a string"));
    }

    #[test]
    fn json_objects_become_string_keyed_maps() {
        let j = serde_json::json!({"n": 2, "x": -1.5, "s": "abs", "l": [1, null], "b": false});
        let v = from_json(&j);
        let m = v.as_map().unwrap();
        let get = |k: &str| m.iter().find(|(a, _)| a.as_str() == Some(k)).unwrap().1.clone();
        assert_eq!(get("n").as_u64(), Some(2));
        assert_eq!(get("x").as_f64(), Some(-1.5));
        assert_eq!(get("s").as_str(), Some("abs"));
        assert_eq!(get("l"), Value::Array(vec![Value::from(1u64), Value::Nil]));
        assert_eq!(get("b"), Value::Boolean(false));
    }
}
