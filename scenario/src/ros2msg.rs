//! ROS 2 message definitions (`ros2msg`) and their CDR encoding, derived from the
//! same serde representation.
//!
//! [`definition`] walks a value with a recording [`serde::Serializer`] and writes the
//! `.msg` text of its type, every nested struct as a dependency after a
//! `MSG: package/Type` separator (the schema format MCAP's `ros2msg` encoding and ROS 2
//! bags use). [`encode_cdr`] walks the same value with a CDR serializer. Both follow
//! serde's field order, so a message and its schema cannot disagree: a field added to
//! `rtarm_protocol::Telemetry` appears in both at once (the pinned schema in
//! `scenario/tests/mcap.rs` then fails until it is updated on purpose).
//!
//! Type mapping: `bool`, `i8`..`i64`, `u8`..`u64`, `f32`, `f64` and `String` map to the ROS 2
//! primitives of the same width; `[T; N]` to the fixed-size array `T[N]` (no length on the
//! wire); `Vec<T>` to the unbounded sequence `T[]` (a `uint32` length first); a struct to a
//! nested message whose ROS 2 name the caller's `name_of` gives. Options, enums and maps
//! have no ROS 2 equivalent and are refused.

use serde::ser::{self, Serialize};
use std::fmt;

/// The shape of a value's type, as the recording serializer saw it.
#[derive(Debug, Clone, PartialEq)]
enum Ty {
    Prim(&'static str),
    /// A fixed-size array `T[N]`.
    Array(Box<Ty>, usize),
    /// An unbounded sequence `T[]`.
    Seq(Box<Ty>),
    Struct(&'static str, Vec<(&'static str, Ty)>),
}

/// Why a type has no ROS 2 definition.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("no ROS 2 message definition: {0}")]
pub struct DefinitionError(String);

impl ser::Error for DefinitionError {
    fn custom<T: fmt::Display>(msg: T) -> Self {
        DefinitionError(msg.to_string())
    }
}

/// The `ros2msg` schema text of `value`'s type: its fields, then each nested
/// message type once, in order of first use. `name_of` maps a Rust struct name to
/// its ROS 2 type name (`package/Type`).
pub fn definition<T: Serialize>(value: &T, name_of: &dyn Fn(&str) -> String) -> Result<String, DefinitionError> {
    let ty = value.serialize(Recorder)?;
    let Ty::Struct(_, fields) = &ty else {
        return Err(DefinitionError("the top-level value is not a struct".into()));
    };
    let mut out = String::new();
    let mut done: Vec<&'static str> = Vec::new();
    let mut pending: Vec<(&'static str, Vec<(&'static str, Ty)>)> = Vec::new();
    write_fields(&mut out, fields, name_of, &mut pending)?;
    while !pending.is_empty() {
        let (name, fields) = pending.remove(0);
        if done.contains(&name) {
            continue;
        }
        done.push(name);
        out.push_str("================================================================================\n");
        out.push_str(&format!("MSG: {}\n", name_of(name)));
        write_fields(&mut out, &fields, name_of, &mut pending)?;
    }
    Ok(out)
}

fn write_fields(
    out: &mut String,
    fields: &[(&'static str, Ty)],
    name_of: &dyn Fn(&str) -> String,
    pending: &mut Vec<(&'static str, Vec<(&'static str, Ty)>)>,
) -> Result<(), DefinitionError> {
    for (name, ty) in fields {
        out.push_str(&format!("{} {name}\n", type_name(ty, name_of, pending)?));
    }
    Ok(())
}

fn type_name(
    ty: &Ty,
    name_of: &dyn Fn(&str) -> String,
    pending: &mut Vec<(&'static str, Vec<(&'static str, Ty)>)>,
) -> Result<String, DefinitionError> {
    Ok(match ty {
        Ty::Prim(p) => (*p).to_string(),
        Ty::Array(elem, n) => format!("{}[{n}]", element_name(elem, name_of, pending)?),
        Ty::Seq(elem) => format!("{}[]", element_name(elem, name_of, pending)?),
        Ty::Struct(name, fields) => {
            pending.push((name, fields.clone()));
            name_of(name)
        }
    })
}

fn element_name(
    ty: &Ty,
    name_of: &dyn Fn(&str) -> String,
    pending: &mut Vec<(&'static str, Vec<(&'static str, Ty)>)>,
) -> Result<String, DefinitionError> {
    match ty {
        Ty::Array(..) | Ty::Seq(..) => Err(DefinitionError("an array of arrays (ROS 2 has none)".into())),
        _ => type_name(ty, name_of, pending),
    }
}

/// CDR, little endian, with its 4-byte encapsulation header (`CDR_LE`): the message
/// encoding `cdr` of MCAP and ROS 2.
pub fn encode_cdr<T: Serialize>(value: &T) -> Result<Vec<u8>, cdr_encoding::Error> {
    let mut out = vec![0x00, 0x01, 0x00, 0x00];
    // Alignment counts from the end of the encapsulation header, as the serializer's own
    // output starts there.
    out.extend(cdr_encoding::to_vec::<T, byteorder::LittleEndian>(value)?);
    Ok(out)
}

/// Decodes what [`encode_cdr`] wrote (the `CDR_LE` header is checked).
pub fn decode_cdr<T: serde::de::DeserializeOwned>(bytes: &[u8]) -> Result<T, String> {
    match bytes {
        [0x00, 0x01, _, _, rest @ ..] => cdr_encoding::from_bytes::<T, byteorder::LittleEndian>(rest)
            .map(|(v, _)| v)
            .map_err(|e| e.to_string()),
        _ => Err(format!("not little-endian CDR: header {:02x?}", &bytes[..bytes.len().min(4)])),
    }
}

// ---------------------------------------------------------------------------------------------
// The recording serializer: returns the Ty of what it is given.
// ---------------------------------------------------------------------------------------------

struct Recorder;

fn unsupported<T>(what: &str) -> Result<T, DefinitionError> {
    Err(DefinitionError(format!("{what} has no ROS 2 message equivalent")))
}

impl ser::Serializer for Recorder {
    type Ok = Ty;
    type Error = DefinitionError;
    type SerializeSeq = Elements;
    type SerializeTuple = Elements;
    type SerializeTupleStruct = Elements;
    type SerializeTupleVariant = ser::Impossible<Ty, DefinitionError>;
    type SerializeMap = ser::Impossible<Ty, DefinitionError>;
    type SerializeStruct = Fields;
    type SerializeStructVariant = ser::Impossible<Ty, DefinitionError>;

    fn serialize_bool(self, _: bool) -> Result<Ty, DefinitionError> {
        Ok(Ty::Prim("bool"))
    }
    fn serialize_i8(self, _: i8) -> Result<Ty, DefinitionError> {
        Ok(Ty::Prim("int8"))
    }
    fn serialize_i16(self, _: i16) -> Result<Ty, DefinitionError> {
        Ok(Ty::Prim("int16"))
    }
    fn serialize_i32(self, _: i32) -> Result<Ty, DefinitionError> {
        Ok(Ty::Prim("int32"))
    }
    fn serialize_i64(self, _: i64) -> Result<Ty, DefinitionError> {
        Ok(Ty::Prim("int64"))
    }
    fn serialize_u8(self, _: u8) -> Result<Ty, DefinitionError> {
        Ok(Ty::Prim("uint8"))
    }
    fn serialize_u16(self, _: u16) -> Result<Ty, DefinitionError> {
        Ok(Ty::Prim("uint16"))
    }
    fn serialize_u32(self, _: u32) -> Result<Ty, DefinitionError> {
        Ok(Ty::Prim("uint32"))
    }
    fn serialize_u64(self, _: u64) -> Result<Ty, DefinitionError> {
        Ok(Ty::Prim("uint64"))
    }
    fn serialize_f32(self, _: f32) -> Result<Ty, DefinitionError> {
        Ok(Ty::Prim("float32"))
    }
    fn serialize_f64(self, _: f64) -> Result<Ty, DefinitionError> {
        Ok(Ty::Prim("float64"))
    }
    fn serialize_char(self, _: char) -> Result<Ty, DefinitionError> {
        unsupported("a char")
    }
    fn serialize_str(self, _: &str) -> Result<Ty, DefinitionError> {
        Ok(Ty::Prim("string"))
    }
    fn serialize_bytes(self, _: &[u8]) -> Result<Ty, DefinitionError> {
        Ok(Ty::Seq(Box::new(Ty::Prim("uint8"))))
    }
    fn serialize_none(self) -> Result<Ty, DefinitionError> {
        unsupported("an Option")
    }
    fn serialize_some<T: ?Sized + Serialize>(self, _: &T) -> Result<Ty, DefinitionError> {
        unsupported("an Option")
    }
    fn serialize_unit(self) -> Result<Ty, DefinitionError> {
        unsupported("()")
    }
    fn serialize_unit_struct(self, name: &'static str) -> Result<Ty, DefinitionError> {
        unsupported(&format!("the unit struct {name}"))
    }
    fn serialize_unit_variant(self, name: &'static str, _: u32, _: &'static str) -> Result<Ty, DefinitionError> {
        unsupported(&format!("the enum {name}"))
    }
    fn serialize_newtype_struct<T: ?Sized + Serialize>(self, _: &'static str, value: &T) -> Result<Ty, DefinitionError> {
        value.serialize(Recorder)
    }
    fn serialize_newtype_variant<T: ?Sized + Serialize>(
        self,
        name: &'static str,
        _: u32,
        _: &'static str,
        _: &T,
    ) -> Result<Ty, DefinitionError> {
        unsupported(&format!("the enum {name}"))
    }
    fn serialize_seq(self, _: Option<usize>) -> Result<Elements, DefinitionError> {
        Ok(Elements { fixed: None, elem: None })
    }
    fn serialize_tuple(self, len: usize) -> Result<Elements, DefinitionError> {
        Ok(Elements { fixed: Some(len), elem: None })
    }
    fn serialize_tuple_struct(self, _: &'static str, len: usize) -> Result<Elements, DefinitionError> {
        Ok(Elements { fixed: Some(len), elem: None })
    }
    fn serialize_tuple_variant(
        self,
        name: &'static str,
        _: u32,
        _: &'static str,
        _: usize,
    ) -> Result<Self::SerializeTupleVariant, DefinitionError> {
        unsupported(&format!("the enum {name}"))
    }
    fn serialize_map(self, _: Option<usize>) -> Result<Self::SerializeMap, DefinitionError> {
        unsupported("a map")
    }
    fn serialize_struct(self, name: &'static str, _: usize) -> Result<Fields, DefinitionError> {
        Ok(Fields { name, fields: Vec::new() })
    }
    fn serialize_struct_variant(
        self,
        name: &'static str,
        _: u32,
        _: &'static str,
        _: usize,
    ) -> Result<Self::SerializeStructVariant, DefinitionError> {
        unsupported(&format!("the enum {name}"))
    }
}

/// Elements of an array (`fixed`) or a sequence: all must have one type.
struct Elements {
    fixed: Option<usize>,
    elem: Option<Ty>,
}

impl Elements {
    fn add<T: ?Sized + Serialize>(&mut self, value: &T) -> Result<(), DefinitionError> {
        let ty = value.serialize(Recorder)?;
        match &self.elem {
            None => self.elem = Some(ty),
            Some(e) if *e == ty => {}
            Some(e) => return Err(DefinitionError(format!("an array mixes element types {e:?} and {ty:?}"))),
        }
        Ok(())
    }
    fn finish(self) -> Result<Ty, DefinitionError> {
        let elem = self.elem.ok_or_else(|| DefinitionError("an empty array or sequence shows no element type".into()))?;
        Ok(match self.fixed {
            Some(n) => Ty::Array(Box::new(elem), n),
            None => Ty::Seq(Box::new(elem)),
        })
    }
}

impl ser::SerializeSeq for Elements {
    type Ok = Ty;
    type Error = DefinitionError;
    fn serialize_element<T: ?Sized + Serialize>(&mut self, value: &T) -> Result<(), DefinitionError> {
        self.add(value)
    }
    fn end(self) -> Result<Ty, DefinitionError> {
        self.finish()
    }
}

impl ser::SerializeTuple for Elements {
    type Ok = Ty;
    type Error = DefinitionError;
    fn serialize_element<T: ?Sized + Serialize>(&mut self, value: &T) -> Result<(), DefinitionError> {
        self.add(value)
    }
    fn end(self) -> Result<Ty, DefinitionError> {
        self.finish()
    }
}

impl ser::SerializeTupleStruct for Elements {
    type Ok = Ty;
    type Error = DefinitionError;
    fn serialize_field<T: ?Sized + Serialize>(&mut self, value: &T) -> Result<(), DefinitionError> {
        self.add(value)
    }
    fn end(self) -> Result<Ty, DefinitionError> {
        self.finish()
    }
}

struct Fields {
    name: &'static str,
    fields: Vec<(&'static str, Ty)>,
}

impl ser::SerializeStruct for Fields {
    type Ok = Ty;
    type Error = DefinitionError;
    fn serialize_field<T: ?Sized + Serialize>(&mut self, key: &'static str, value: &T) -> Result<(), DefinitionError> {
        self.fields.push((key, value.serialize(Recorder)?));
        Ok(())
    }
    fn end(self) -> Result<Ty, DefinitionError> {
        Ok(Ty::Struct(self.name, self.fields))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(serde::Serialize, serde::Deserialize, Debug, PartialEq)]
    struct Inner {
        a: u8,
        b: f64,
    }
    #[derive(serde::Serialize, serde::Deserialize, Debug, PartialEq)]
    struct Outer {
        flag: bool,
        inner: Inner,
        fixed: [u32; 3],
        names: Vec<String>,
        again: Inner,
    }

    fn sample() -> Outer {
        Outer { flag: true, inner: Inner { a: 7, b: -1.5 }, fixed: [1, 2, 3], names: vec!["x".into(), "yz".into()], again: Inner { a: 1, b: 2.0 } }
    }

    #[test]
    fn definition_lists_fields_then_each_nested_type_once() {
        let d = definition(&sample(), &|n| format!("pkg/{n}")).unwrap();
        let sep = "================================================================================";
        assert_eq!(
            d,
            format!("bool flag\npkg/Inner inner\nuint32[3] fixed\nstring[] names\npkg/Inner again\n{sep}\nMSG: pkg/Inner\nuint8 a\nfloat64 b\n")
        );
    }

    #[test]
    fn cdr_aligns_each_primitive_to_its_size_from_the_encapsulation_header() {
        let bytes = encode_cdr(&sample()).unwrap();
        let mut want = vec![0u8, 1, 0, 0];
        want.push(1); // flag
        want.push(7); // inner.a at 1
        want.extend([0u8; 6]); // pad to 8
        want.extend((-1.5f64).to_le_bytes()); // inner.b at 8
        for v in [1u32, 2, 3] {
            want.extend(v.to_le_bytes()); // fixed: no length, at 16
        }
        want.extend(2u32.to_le_bytes()); // names: length 2, at 28
        want.extend(2u32.to_le_bytes()); // "x" + NUL
        want.extend(b"x\0");
        want.extend([0u8; 2]); // pad to 40
        want.extend(3u32.to_le_bytes()); // "yz" + NUL
        want.extend(b"yz\0");
        want.push(1); // again.a at 47
        want.extend(2.0f64.to_le_bytes()); // again.b at 48
        assert_eq!(bytes, want);
        assert_eq!(decode_cdr::<Outer>(&bytes).unwrap(), sample());
    }

    #[test]
    fn options_enums_and_empty_sequences_are_refused_by_name() {
        #[derive(serde::Serialize)]
        struct WithOption {
            o: Option<u8>,
        }
        let e = definition(&WithOption { o: Some(1) }, &|n| n.to_string()).unwrap_err();
        assert!(e.to_string().contains("Option"), "{e}");
        #[derive(serde::Serialize)]
        struct WithEmpty {
            v: Vec<u8>,
        }
        let e = definition(&WithEmpty { v: vec![] }, &|n| n.to_string()).unwrap_err();
        assert!(e.to_string().contains("empty"), "{e}");
        assert!(decode_cdr::<Inner>(&[0, 0, 0, 0, 1]).unwrap_err().contains("not little-endian"));
    }
}
