//! The JSON form of every message, derived field by field from its one definition (the
//! `message!` macro in this crate): what the recordings, the live view and `isochronctl --json`
//! write, and what the reader turns back into the wire type.
//!
//! A field is written as its Rust value: integers as integers, arrays as arrays, a nested message
//! as an object. Non-finite numbers are written as `null` (JSON has no NaN) and read back as NaN;
//! every finite `f64` reads back bit for bit (with serde_json's `float_roundtrip`, which the
//! recorder turns on). A field's definition may name a form of its own:
//!
//! - `=> len(n)`: an array of which only the first `self.n` entries are in use (a 3-D latent is
//!   3 numbers, not 32); read back zero-filled;
//! - `=> text`: a byte array holding UTF-8 text, NUL-padded, as a string;
//! - `=> code(E)`: a wire enum's discriminant, as the variant's name (an unknown one as its
//!   number);
//! - `=> flag`: a `u32` that is 0 or 1, as a boolean;
//! - `=> bits(NAMES)`: a bit set, as its number, and beside it `<field>_names` with the names of
//!   the bits set (written for readers, ignored when read back).

use serde_json::{Map, Value};

/// A JSON value that does not make the field it should: where (the field's path) and why.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{}: {problem}", if path.is_empty() { "the message".to_string() } else { path.join(".") })]
pub struct JsonError {
    /// The field's path from the message (`wake_latency.p50`); empty for the message itself.
    pub path: Vec<&'static str>,
    /// What is wrong with it.
    pub problem: String,
}

impl JsonError {
    /// A problem with the value at hand.
    pub fn new(problem: impl Into<String>) -> Self {
        Self { path: Vec::new(), problem: problem.into() }
    }

    /// The same problem, one field further out.
    pub fn in_field(mut self, field: &'static str) -> Self {
        self.path.insert(0, field);
        self
    }
}

/// A value with a JSON form: every field type of a message.
pub trait Field: Sized {
    /// The JSON form.
    fn to_json(&self) -> Value;
    /// The value back from its JSON form.
    fn from_json(v: &Value) -> Result<Self, JsonError>;
    /// The JSON Schema of the form.
    fn schema() -> Value;
}

macro_rules! integer_field {
    ($($t:ty),+) => {$(
        impl Field for $t {
            fn to_json(&self) -> Value {
                Value::from(*self)
            }
            fn from_json(v: &Value) -> Result<Self, JsonError> {
                v.as_u64()
                    .and_then(|n| <$t>::try_from(n).ok())
                    .ok_or_else(|| JsonError::new(format!("{v} is not a {}", stringify!($t))))
            }
            fn schema() -> Value {
                serde_json::json!({ "type": "integer", "minimum": 0 })
            }
        }
    )+};
}

integer_field!(u8, u32, u64);

impl Field for f64 {
    fn to_json(&self) -> Value {
        serde_json::Number::from_f64(*self).map_or(Value::Null, Value::Number)
    }
    fn from_json(v: &Value) -> Result<Self, JsonError> {
        match v {
            Value::Null => Ok(f64::NAN),
            v => v.as_f64().ok_or_else(|| JsonError::new(format!("{v} is not a number"))),
        }
    }
    fn schema() -> Value {
        serde_json::json!({ "type": ["number", "null"] })
    }
}

fn elements(v: &Value, at_most: usize) -> Result<&Vec<Value>, JsonError> {
    let items = v.as_array().ok_or_else(|| JsonError::new(format!("{v} is not an array")))?;
    if items.len() > at_most {
        return Err(JsonError::new(format!("{} entries, at most {at_most} fit", items.len())));
    }
    Ok(items)
}

/// The first `items.len()` entries read, the rest `T::default()`.
fn filled<T: Field + Copy + Default, const N: usize>(items: &[Value]) -> Result<[T; N], JsonError> {
    let mut out = [T::default(); N];
    for (i, (slot, v)) in out.iter_mut().zip(items).enumerate() {
        *slot = T::from_json(v).map_err(|e| JsonError::new(format!("entry {i}: {e}")))?;
    }
    Ok(out)
}

impl<T: Field + Copy + Default, const N: usize> Field for [T; N] {
    fn to_json(&self) -> Value {
        Value::Array(self.iter().map(Field::to_json).collect())
    }
    fn from_json(v: &Value) -> Result<Self, JsonError> {
        let items = elements(v, N)?;
        if items.len() != N {
            return Err(JsonError::new(format!("{} entries, expected {N}", items.len())));
        }
        filled(items)
    }
    fn schema() -> Value {
        serde_json::json!({ "type": "array", "items": T::schema(), "minItems": N, "maxItems": N })
    }
}

/// `=> len(n)`: the first `len` entries.
pub fn prefix<T: Field, const N: usize>(a: &[T; N], len: u32) -> Value {
    Value::Array(a[..(len as usize).min(N)].iter().map(Field::to_json).collect())
}

/// `=> len(n)` read back: at most `N` entries, the rest zero.
pub fn read_prefix<T: Field + Copy + Default, const N: usize>(v: &Value) -> Result<[T; N], JsonError> {
    filled(elements(v, N)?)
}

/// An array that may be written in part (`=> len(n)`).
pub trait Prefixed {
    /// The schema of its written part.
    fn prefix_schema() -> Value;
}

impl<T: Field, const N: usize> Prefixed for [T; N] {
    fn prefix_schema() -> Value {
        serde_json::json!({ "type": "array", "items": T::schema(), "maxItems": N })
    }
}

/// `=> text`: the bytes up to the first NUL, as a string (invalid UTF-8 replaced).
pub fn text<const N: usize>(a: &[u8; N]) -> Value {
    let end = a.iter().position(|&b| b == 0).unwrap_or(N);
    Value::from(String::from_utf8_lossy(&a[..end]))
}

/// `=> text` read back: the string's bytes, NUL-padded.
pub fn read_text<const N: usize>(v: &Value) -> Result<[u8; N], JsonError> {
    let s = v.as_str().ok_or_else(|| JsonError::new(format!("{v} is not a string")))?;
    if s.len() > N {
        return Err(JsonError::new(format!("{} bytes, at most {N} fit", s.len())));
    }
    let mut out = [0u8; N];
    out[..s.len()].copy_from_slice(s.as_bytes());
    Ok(out)
}

/// A byte array that holds text (`=> text`).
pub trait TextField {
    /// The schema of its text.
    fn text_schema() -> Value;
}

impl<const N: usize> TextField for [u8; N] {
    fn text_schema() -> Value {
        serde_json::json!({ "type": "string", "maxLength": N })
    }
}

/// `=> code(E)`: the variant's name, or the unknown discriminant as a number.
pub fn code<E: crate::WireEnum>(c: u32) -> Value {
    E::try_from(c).map_or(Value::from(c), |e| Value::from(e.label()))
}

/// `=> code(E)` read back: a variant's name or a discriminant.
pub fn read_code<E: crate::WireEnum>(v: &Value) -> Result<u32, JsonError> {
    match v.as_str() {
        Some(name) => E::ALL_VARIANTS
            .iter()
            .find(|e| e.label() == name)
            .map(|e| (*e).into())
            .ok_or_else(|| JsonError::new(format!("'{name}' is none of {}", E::ENUM_NAME))),
        None => u32::from_json(v),
    }
}

/// The schema of `=> code(E)`.
pub fn code_schema<E: crate::WireEnum>() -> Value {
    let names: Vec<&str> = E::ALL_VARIANTS.iter().map(|e| e.label()).collect();
    serde_json::json!({ "type": ["string", "integer"], "enum": names })
}

/// `=> flag`: 0 or 1 as a boolean (any other value as its number).
pub fn flag(v: u32) -> Value {
    match v {
        0 => Value::Bool(false),
        1 => Value::Bool(true),
        v => Value::from(v),
    }
}

/// `=> flag` read back.
pub fn read_flag(v: &Value) -> Result<u32, JsonError> {
    match v {
        Value::Bool(b) => Ok(u32::from(*b)),
        v => u32::from_json(v),
    }
}

/// The schema of `=> flag`.
pub fn flag_schema() -> Value {
    serde_json::json!({ "type": ["boolean", "integer"] })
}

/// `=> bits(NAMES)`: the names of the bits set.
pub fn bit_names(bits: u32, names: &[(u32, &str)]) -> Value {
    Value::Array(names.iter().filter(|(bit, _)| bits & bit != 0).map(|(_, n)| Value::from(*n)).collect())
}

/// The schema of a `<field>_names` list.
pub fn bit_names_schema() -> Value {
    serde_json::json!({ "type": "array", "items": { "type": "string" } })
}

/// A field's schema with its doc comment as the description.
pub fn described(mut schema: Value, doc: &str) -> Value {
    let text: Vec<&str> = doc.lines().map(str::trim).filter(|l| !l.is_empty()).collect();
    if let Value::Object(m) = &mut schema {
        m.insert("description".into(), Value::from(text.join(" ")));
    }
    schema
}

/// The object a message's JSON form is, or an error.
pub fn object(v: &Value) -> Result<&Map<String, Value>, JsonError> {
    v.as_object().ok_or_else(|| JsonError::new(format!("{v} is not an object")))
}

/// The field `name` of `obj` (a missing field is an error: a recording of another layout version).
pub fn get<'a>(obj: &'a Map<String, Value>, name: &'static str) -> Result<&'a Value, JsonError> {
    obj.get(name).ok_or_else(|| JsonError::new("missing (written by another version of isochron?)").in_field(name))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn numbers_round_trip_bit_for_bit_and_non_finite_ones_as_null() {
        let a = [1.0 / 3.0, -2e-300, f64::MIN_POSITIVE, 1e300, std::f64::consts::PI, -0.0];
        let back = <[f64; 6]>::from_json(&serde_json::from_str(&a.to_json().to_string()).unwrap()).unwrap();
        assert_eq!(back.map(f64::to_bits), a.map(f64::to_bits));
        assert_eq!(f64::NAN.to_json(), Value::Null);
        assert!(f64::from_json(&Value::Null).unwrap().is_nan());
        assert_eq!(
            <[f64; 6]>::from_json(&[0.0; 5].to_json()).unwrap_err().to_string(),
            "the message: 5 entries, expected 6"
        );
    }

    #[test]
    fn prefixes_and_texts_fill_the_rest_with_zeros_and_refuse_what_does_not_fit() {
        let a = [1.0, 2.0, 3.0, 0.0];
        assert_eq!(prefix(&a, 2), serde_json::json!([1.0, 2.0]));
        assert_eq!(read_prefix::<f64, 4>(&serde_json::json!([1.0, 2.0])).unwrap(), [1.0, 2.0, 0.0, 0.0]);
        assert!(read_prefix::<f64, 1>(&serde_json::json!([1.0, 2.0])).is_err());
        let t: [u8; 8] = read_text(&Value::from("héllo")).unwrap();
        assert_eq!(text(&t), Value::from("héllo"));
        assert!(read_text::<2>(&Value::from("abc")).is_err());
    }
}
