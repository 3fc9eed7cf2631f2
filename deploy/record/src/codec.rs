//! The JSON of a recorded message, through serde: [`to_writer`] and [`from_slice`].
//!
//! serde_json writes a finite `f64` in the shortest form that reads back to the same bits
//! (ryu; `-0.0` keeps its sign), but a non-finite one as `null`, and its `Formatter` is
//! only told "null", not which value it was. So the serializer given to a message is a
//! thin wrapper of serde_json's ([`Floats`]) that writes every other value as serde_json
//! does and a non-finite float as the string of [`non_finite_text`]: `"inf"`, `"-inf"`,
//! `"NaN"` for the default quiet NaN and `"NaN:0x<16 hex digits>"` for any other NaN.
//! The deserializer is the matching wrapper ([`Lenient`]): a float field takes a JSON
//! number or one of those strings, so every message comes back bit for bit. The
//! wrappers pass everything else through unchanged and reach every nested value (arrays,
//! structs, options, maps, enums), so any serde type is encoded the same way.

use serde::de::{self, DeserializeOwned, DeserializeSeed, Deserializer, Visitor};
use serde::ser::{self, Serialize, Serializer};
use std::borrow::Cow;
use std::fmt;

/// Appends `value`'s recorded JSON to `out`.
pub fn to_writer<T: Serialize + ?Sized>(
    out: &mut Vec<u8>,
    value: &T,
) -> Result<(), serde_json::Error> {
    let mut json = serde_json::Serializer::new(out);
    value.serialize(Floats(&mut json))
}

/// `value`'s recorded JSON.
pub fn to_string<T: Serialize + ?Sized>(value: &T) -> Result<String, serde_json::Error> {
    let mut out = Vec::with_capacity(512);
    to_writer(&mut out, value)?;
    // serde_json writes UTF-8 only.
    Ok(String::from_utf8(out).unwrap_or_default())
}

/// A value from its recorded JSON (the whole of `bytes`, surrounding whitespace allowed).
pub fn from_slice<T: DeserializeOwned>(bytes: &[u8]) -> Result<T, serde_json::Error> {
    let mut json = serde_json::Deserializer::from_slice(bytes);
    let value = T::deserialize(Lenient(&mut json))?;
    json.end()?;
    Ok(value)
}

/// The text of a non-finite `f64` (see the module documentation); `None` if finite.
pub fn non_finite_text(x: f64) -> Option<Cow<'static, str>> {
    if x.is_finite() {
        None
    } else if x.is_nan() {
        Some(if x.to_bits() == f64::NAN.to_bits() {
            Cow::Borrowed("NaN")
        } else {
            Cow::Owned(format!("NaN:0x{:016x}", x.to_bits()))
        })
    } else if x > 0.0 {
        Some(Cow::Borrowed("inf"))
    } else {
        Some(Cow::Borrowed("-inf"))
    }
}

/// The `f64` of a [`non_finite_text`]; `None` for any other string (`"NaN:0x…"` must
/// name a NaN).
pub fn parse_non_finite(s: &str) -> Option<f64> {
    match s {
        "NaN" => Some(f64::NAN),
        "inf" => Some(f64::INFINITY),
        "-inf" => Some(f64::NEG_INFINITY),
        other => {
            let hex = other.strip_prefix("NaN:0x")?;
            if hex.len() != 16 {
                return None;
            }
            let x = f64::from_bits(u64::from_str_radix(hex, 16).ok()?);
            x.is_nan().then_some(x)
        }
    }
}

// ---------------------------------------------------------------------------------
// Writing

/// A serializer that writes non-finite floats as strings and everything else as the
/// serializer it wraps.
pub struct Floats<S>(pub S);

/// A value whose nested values are serialized through [`Floats`].
struct Nested<'a, T: ?Sized>(&'a T);

impl<T: Serialize + ?Sized> Serialize for Nested<'_, T> {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        self.0.serialize(Floats(s))
    }
}

macro_rules! forward_scalars {
    ($($f:ident($t:ty)),* $(,)?) => {$(
        fn $f(self, v: $t) -> Result<S::Ok, S::Error> {
            self.0.$f(v)
        }
    )*};
}

impl<S: Serializer> Serializer for Floats<S> {
    type Ok = S::Ok;
    type Error = S::Error;
    type SerializeSeq = Floats<S::SerializeSeq>;
    type SerializeTuple = Floats<S::SerializeTuple>;
    type SerializeTupleStruct = Floats<S::SerializeTupleStruct>;
    type SerializeTupleVariant = Floats<S::SerializeTupleVariant>;
    type SerializeMap = Floats<S::SerializeMap>;
    type SerializeStruct = Floats<S::SerializeStruct>;
    type SerializeStructVariant = Floats<S::SerializeStructVariant>;

    forward_scalars!(
        serialize_bool(bool),
        serialize_i8(i8),
        serialize_i16(i16),
        serialize_i32(i32),
        serialize_i64(i64),
        serialize_i128(i128),
        serialize_u8(u8),
        serialize_u16(u16),
        serialize_u32(u32),
        serialize_u64(u64),
        serialize_u128(u128),
        serialize_char(char),
        serialize_str(&str),
        serialize_bytes(&[u8]),
    );

    fn serialize_f32(self, v: f32) -> Result<S::Ok, S::Error> {
        match non_finite_text(f64::from(v)) {
            None => self.0.serialize_f32(v),
            Some(text) => self.0.serialize_str(&text),
        }
    }

    fn serialize_f64(self, v: f64) -> Result<S::Ok, S::Error> {
        match non_finite_text(v) {
            None => self.0.serialize_f64(v),
            Some(text) => self.0.serialize_str(&text),
        }
    }

    fn serialize_none(self) -> Result<S::Ok, S::Error> {
        self.0.serialize_none()
    }

    fn serialize_some<T: Serialize + ?Sized>(self, v: &T) -> Result<S::Ok, S::Error> {
        self.0.serialize_some(&Nested(v))
    }

    fn serialize_unit(self) -> Result<S::Ok, S::Error> {
        self.0.serialize_unit()
    }

    fn serialize_unit_struct(self, name: &'static str) -> Result<S::Ok, S::Error> {
        self.0.serialize_unit_struct(name)
    }

    fn serialize_unit_variant(
        self,
        name: &'static str,
        index: u32,
        variant: &'static str,
    ) -> Result<S::Ok, S::Error> {
        self.0.serialize_unit_variant(name, index, variant)
    }

    fn serialize_newtype_struct<T: Serialize + ?Sized>(
        self,
        name: &'static str,
        v: &T,
    ) -> Result<S::Ok, S::Error> {
        self.0.serialize_newtype_struct(name, &Nested(v))
    }

    fn serialize_newtype_variant<T: Serialize + ?Sized>(
        self,
        name: &'static str,
        index: u32,
        variant: &'static str,
        v: &T,
    ) -> Result<S::Ok, S::Error> {
        self.0
            .serialize_newtype_variant(name, index, variant, &Nested(v))
    }

    fn serialize_seq(self, len: Option<usize>) -> Result<Self::SerializeSeq, S::Error> {
        self.0.serialize_seq(len).map(Floats)
    }

    fn serialize_tuple(self, len: usize) -> Result<Self::SerializeTuple, S::Error> {
        self.0.serialize_tuple(len).map(Floats)
    }

    fn serialize_tuple_struct(
        self,
        name: &'static str,
        len: usize,
    ) -> Result<Self::SerializeTupleStruct, S::Error> {
        self.0.serialize_tuple_struct(name, len).map(Floats)
    }

    fn serialize_tuple_variant(
        self,
        name: &'static str,
        index: u32,
        variant: &'static str,
        len: usize,
    ) -> Result<Self::SerializeTupleVariant, S::Error> {
        self.0
            .serialize_tuple_variant(name, index, variant, len)
            .map(Floats)
    }

    fn serialize_map(self, len: Option<usize>) -> Result<Self::SerializeMap, S::Error> {
        self.0.serialize_map(len).map(Floats)
    }

    fn serialize_struct(
        self,
        name: &'static str,
        len: usize,
    ) -> Result<Self::SerializeStruct, S::Error> {
        self.0.serialize_struct(name, len).map(Floats)
    }

    fn serialize_struct_variant(
        self,
        name: &'static str,
        index: u32,
        variant: &'static str,
        len: usize,
    ) -> Result<Self::SerializeStructVariant, S::Error> {
        self.0
            .serialize_struct_variant(name, index, variant, len)
            .map(Floats)
    }

    fn collect_str<T: fmt::Display + ?Sized>(self, v: &T) -> Result<S::Ok, S::Error> {
        self.0.collect_str(v)
    }

    fn is_human_readable(&self) -> bool {
        self.0.is_human_readable()
    }
}

/// The compound serializers: each element goes through [`Floats`] again.
macro_rules! compound {
    ($trait:ident, $method:ident $(, $key:ident: $kt:ty)?) => {
        impl<S: ser::$trait> ser::$trait for Floats<S> {
            type Ok = S::Ok;
            type Error = S::Error;
            fn $method<T: Serialize + ?Sized>(&mut self, $($key: $kt,)? v: &T) -> Result<(), S::Error> {
                self.0.$method($($key,)? &Nested(v))
            }
            fn end(self) -> Result<S::Ok, S::Error> {
                self.0.end()
            }
        }
    };
}

compound!(SerializeSeq, serialize_element);
compound!(SerializeTuple, serialize_element);
compound!(SerializeTupleStruct, serialize_field);
compound!(SerializeTupleVariant, serialize_field);

impl<S: ser::SerializeStruct> ser::SerializeStruct for Floats<S> {
    type Ok = S::Ok;
    type Error = S::Error;
    fn serialize_field<T: Serialize + ?Sized>(
        &mut self,
        key: &'static str,
        v: &T,
    ) -> Result<(), S::Error> {
        self.0.serialize_field(key, &Nested(v))
    }
    fn skip_field(&mut self, key: &'static str) -> Result<(), S::Error> {
        self.0.skip_field(key)
    }
    fn end(self) -> Result<S::Ok, S::Error> {
        self.0.end()
    }
}

impl<S: ser::SerializeStructVariant> ser::SerializeStructVariant for Floats<S> {
    type Ok = S::Ok;
    type Error = S::Error;
    fn serialize_field<T: Serialize + ?Sized>(
        &mut self,
        key: &'static str,
        v: &T,
    ) -> Result<(), S::Error> {
        self.0.serialize_field(key, &Nested(v))
    }
    fn skip_field(&mut self, key: &'static str) -> Result<(), S::Error> {
        self.0.skip_field(key)
    }
    fn end(self) -> Result<S::Ok, S::Error> {
        self.0.end()
    }
}

impl<S: ser::SerializeMap> ser::SerializeMap for Floats<S> {
    type Ok = S::Ok;
    type Error = S::Error;
    fn serialize_key<T: Serialize + ?Sized>(&mut self, k: &T) -> Result<(), S::Error> {
        self.0.serialize_key(&Nested(k))
    }
    fn serialize_value<T: Serialize + ?Sized>(&mut self, v: &T) -> Result<(), S::Error> {
        self.0.serialize_value(&Nested(v))
    }
    fn serialize_entry<K: Serialize + ?Sized, V: Serialize + ?Sized>(
        &mut self,
        k: &K,
        v: &V,
    ) -> Result<(), S::Error> {
        self.0.serialize_entry(&Nested(k), &Nested(v))
    }
    fn end(self) -> Result<S::Ok, S::Error> {
        self.0.end()
    }
}

// ---------------------------------------------------------------------------------
// Reading

/// A deserializer whose floats also take the strings of [`non_finite_text`], and which
/// reads everything else as the deserializer it wraps.
pub struct Lenient<D>(pub D);

/// A seed (a nested value's deserialization) run on [`Lenient`].
struct Seed<T>(T);

impl<'de, T: DeserializeSeed<'de>> DeserializeSeed<'de> for Seed<T> {
    type Value = T::Value;
    fn deserialize<D: Deserializer<'de>>(self, d: D) -> Result<T::Value, D::Error> {
        self.0.deserialize(Lenient(d))
    }
}

/// A visitor whose nested values (elements, entries, options, variants) are read
/// through [`Lenient`].
struct Wrap<V>(V);

/// The visitor of a float: a number as given, or a non-finite text.
struct Float<V>(V);

macro_rules! forward_deserialize {
    ($($f:ident),* $(,)?) => {$(
        fn $f<V: Visitor<'de>>(self, v: V) -> Result<V::Value, D::Error> {
            self.0.$f(Wrap(v))
        }
    )*};
}

impl<'de, D: Deserializer<'de>> Deserializer<'de> for Lenient<D> {
    type Error = D::Error;

    forward_deserialize!(
        deserialize_any,
        deserialize_bool,
        deserialize_i8,
        deserialize_i16,
        deserialize_i32,
        deserialize_i64,
        deserialize_i128,
        deserialize_u8,
        deserialize_u16,
        deserialize_u32,
        deserialize_u64,
        deserialize_u128,
        deserialize_char,
        deserialize_str,
        deserialize_string,
        deserialize_bytes,
        deserialize_byte_buf,
        deserialize_option,
        deserialize_unit,
        deserialize_seq,
        deserialize_map,
        deserialize_identifier,
        deserialize_ignored_any,
    );

    fn deserialize_f32<V: Visitor<'de>>(self, v: V) -> Result<V::Value, D::Error> {
        self.0.deserialize_any(Float(v))
    }

    fn deserialize_f64<V: Visitor<'de>>(self, v: V) -> Result<V::Value, D::Error> {
        self.0.deserialize_any(Float(v))
    }

    fn deserialize_unit_struct<V: Visitor<'de>>(
        self,
        name: &'static str,
        v: V,
    ) -> Result<V::Value, D::Error> {
        self.0.deserialize_unit_struct(name, Wrap(v))
    }

    fn deserialize_newtype_struct<V: Visitor<'de>>(
        self,
        name: &'static str,
        v: V,
    ) -> Result<V::Value, D::Error> {
        self.0.deserialize_newtype_struct(name, Wrap(v))
    }

    fn deserialize_tuple<V: Visitor<'de>>(self, len: usize, v: V) -> Result<V::Value, D::Error> {
        self.0.deserialize_tuple(len, Wrap(v))
    }

    fn deserialize_tuple_struct<V: Visitor<'de>>(
        self,
        name: &'static str,
        len: usize,
        v: V,
    ) -> Result<V::Value, D::Error> {
        self.0.deserialize_tuple_struct(name, len, Wrap(v))
    }

    fn deserialize_struct<V: Visitor<'de>>(
        self,
        name: &'static str,
        fields: &'static [&'static str],
        v: V,
    ) -> Result<V::Value, D::Error> {
        self.0.deserialize_struct(name, fields, Wrap(v))
    }

    fn deserialize_enum<V: Visitor<'de>>(
        self,
        name: &'static str,
        variants: &'static [&'static str],
        v: V,
    ) -> Result<V::Value, D::Error> {
        self.0.deserialize_enum(name, variants, Wrap(v))
    }

    fn is_human_readable(&self) -> bool {
        self.0.is_human_readable()
    }
}

macro_rules! forward_visit {
    ($($f:ident($t:ty)),* $(,)?) => {$(
        fn $f<E: de::Error>(self, x: $t) -> Result<V::Value, E> {
            self.0.$f(x)
        }
    )*};
}

impl<'de, V: Visitor<'de>> Visitor<'de> for Wrap<V> {
    type Value = V::Value;

    fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        self.0.expecting(f)
    }

    forward_visit!(
        visit_bool(bool),
        visit_i8(i8),
        visit_i16(i16),
        visit_i32(i32),
        visit_i64(i64),
        visit_i128(i128),
        visit_u8(u8),
        visit_u16(u16),
        visit_u32(u32),
        visit_u64(u64),
        visit_u128(u128),
        visit_f32(f32),
        visit_f64(f64),
        visit_char(char),
        visit_str(&str),
        visit_borrowed_str(&'de str),
        visit_string(String),
        visit_bytes(&[u8]),
        visit_borrowed_bytes(&'de [u8]),
        visit_byte_buf(Vec<u8>),
    );

    fn visit_none<E: de::Error>(self) -> Result<V::Value, E> {
        self.0.visit_none()
    }

    fn visit_unit<E: de::Error>(self) -> Result<V::Value, E> {
        self.0.visit_unit()
    }

    fn visit_some<D: Deserializer<'de>>(self, d: D) -> Result<V::Value, D::Error> {
        self.0.visit_some(Lenient(d))
    }

    fn visit_newtype_struct<D: Deserializer<'de>>(self, d: D) -> Result<V::Value, D::Error> {
        self.0.visit_newtype_struct(Lenient(d))
    }

    fn visit_seq<A: de::SeqAccess<'de>>(self, seq: A) -> Result<V::Value, A::Error> {
        self.0.visit_seq(Wrap(seq))
    }

    fn visit_map<A: de::MapAccess<'de>>(self, map: A) -> Result<V::Value, A::Error> {
        self.0.visit_map(Wrap(map))
    }

    fn visit_enum<A: de::EnumAccess<'de>>(self, data: A) -> Result<V::Value, A::Error> {
        self.0.visit_enum(Wrap(data))
    }
}

impl<'de, V: Visitor<'de>> Visitor<'de> for Float<V> {
    type Value = V::Value;

    fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        self.0.expecting(f)?;
        f.write_str(" or \"NaN\", \"NaN:0x<bits>\", \"inf\", \"-inf\"")
    }

    forward_visit!(
        visit_i64(i64),
        visit_u64(u64),
        visit_i128(i128),
        visit_u128(u128),
        visit_f64(f64),
    );

    fn visit_str<E: de::Error>(self, s: &str) -> Result<V::Value, E> {
        match parse_non_finite(s) {
            Some(x) => self.0.visit_f64(x),
            None => Err(E::invalid_value(de::Unexpected::Str(s), &self)),
        }
    }
}

impl<'de, A: de::SeqAccess<'de>> de::SeqAccess<'de> for Wrap<A> {
    type Error = A::Error;
    fn next_element_seed<T: DeserializeSeed<'de>>(
        &mut self,
        seed: T,
    ) -> Result<Option<T::Value>, A::Error> {
        self.0.next_element_seed(Seed(seed))
    }
    fn size_hint(&self) -> Option<usize> {
        self.0.size_hint()
    }
}

impl<'de, A: de::MapAccess<'de>> de::MapAccess<'de> for Wrap<A> {
    type Error = A::Error;
    fn next_key_seed<K: DeserializeSeed<'de>>(
        &mut self,
        seed: K,
    ) -> Result<Option<K::Value>, A::Error> {
        self.0.next_key_seed(Seed(seed))
    }
    fn next_value_seed<T: DeserializeSeed<'de>>(&mut self, seed: T) -> Result<T::Value, A::Error> {
        self.0.next_value_seed(Seed(seed))
    }
    fn size_hint(&self) -> Option<usize> {
        self.0.size_hint()
    }
}

impl<'de, A: de::EnumAccess<'de>> de::EnumAccess<'de> for Wrap<A> {
    type Error = A::Error;
    type Variant = Wrap<A::Variant>;
    fn variant_seed<T: DeserializeSeed<'de>>(
        self,
        seed: T,
    ) -> Result<(T::Value, Self::Variant), A::Error> {
        self.0
            .variant_seed(Seed(seed))
            .map(|(value, variant)| (value, Wrap(variant)))
    }
}

impl<'de, A: de::VariantAccess<'de>> de::VariantAccess<'de> for Wrap<A> {
    type Error = A::Error;
    fn unit_variant(self) -> Result<(), A::Error> {
        self.0.unit_variant()
    }
    fn newtype_variant_seed<T: DeserializeSeed<'de>>(self, seed: T) -> Result<T::Value, A::Error> {
        self.0.newtype_variant_seed(Seed(seed))
    }
    fn tuple_variant<V: Visitor<'de>>(self, len: usize, v: V) -> Result<V::Value, A::Error> {
        self.0.tuple_variant(len, Wrap(v))
    }
    fn struct_variant<V: Visitor<'de>>(
        self,
        fields: &'static [&'static str],
        v: V,
    ) -> Result<V::Value, A::Error> {
        self.0.struct_variant(fields, Wrap(v))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde::{Deserialize, Serialize};
    use std::collections::BTreeMap;

    fn round_trip(x: f64) -> f64 {
        from_slice(to_string(&x).unwrap().as_bytes()).unwrap()
    }

    #[test]
    fn floats_come_back_bit_for_bit() {
        let odd_nan = f64::from_bits(0x7ff4_0000_0000_0001);
        let negative_nan = f64::from_bits(0xfff8_0000_0000_0000);
        for x in [
            0.0,
            -0.0,
            1.0,
            0.1,
            -1.5e-300,
            f64::MIN_POSITIVE,
            5e-324,
            f64::MAX,
            f64::MIN,
            std::f64::consts::PI,
            1.0 / 3.0,
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::NAN,
            odd_nan,
            negative_nan,
        ] {
            assert_eq!(round_trip(x).to_bits(), x.to_bits(), "{x:?}");
        }
    }

    #[test]
    fn floats_are_written_as_documented() {
        let text = |x: f64| to_string(&x).unwrap();
        assert_eq!(text(0.1), "0.1", "shortest form");
        assert_eq!(text(1.0), "1.0");
        assert_eq!(text(-0.0), "-0.0");
        assert_eq!(text(1e300), "1e+300");
        assert_eq!(text(f64::NAN), "\"NaN\"");
        assert_eq!(text(f64::INFINITY), "\"inf\"");
        assert_eq!(text(f64::NEG_INFINITY), "\"-inf\"");
        assert_eq!(
            text(f64::from_bits(0x7ff8_dead_beef_0001)),
            "\"NaN:0x7ff8deadbeef0001\""
        );
        // Integers and other values are serde_json's.
        assert_eq!(
            to_string(&[u64::MAX, 0]).unwrap(),
            "[18446744073709551615,0]"
        );
        assert_eq!(to_string("a\"\n").unwrap(), r#""a\"\n""#);
    }

    #[test]
    fn a_float_field_refuses_other_strings() {
        for bad in [
            "\"nan\"",
            "\"NaN:0x0000000000000001\"",
            "\"NaN:0x7ff8\"",
            "\"Infinity\"",
            "null",
            "true",
        ] {
            assert!(from_slice::<f64>(bad.as_bytes()).is_err(), "{bad}");
        }
        // Integers are numbers too.
        assert_eq!(from_slice::<f64>(b"3").unwrap(), 3.0);
        assert_eq!(from_slice::<f64>(b"-3").unwrap(), -3.0);
        assert!(from_slice::<f64>(b"1.0 x").is_err(), "trailing text");
    }

    #[derive(Debug, PartialEq, Serialize, Deserialize)]
    enum Shape {
        Point,
        Circle(f64),
        Pair(f64, f64),
        Box { w: f64, h: f64 },
    }

    #[derive(Debug, PartialEq, Serialize, Deserialize)]
    struct Nest(f64);

    #[derive(Debug, PartialEq, Serialize, Deserialize)]
    struct Everything {
        a: Option<f64>,
        b: Vec<[f64; 2]>,
        c: BTreeMap<String, f64>,
        d: (f64, u32),
        e: Vec<Shape>,
        f: Nest,
        g: Option<Box<Everything>>,
    }

    #[test]
    fn nested_floats_of_every_serde_shape_come_back() {
        let inner = Everything {
            a: None,
            b: vec![],
            c: BTreeMap::new(),
            d: (f64::NEG_INFINITY, 1),
            e: vec![Shape::Point],
            f: Nest(f64::INFINITY),
            g: None,
        };
        let v = Everything {
            a: Some(f64::INFINITY),
            b: vec![[1.5, f64::NEG_INFINITY]],
            c: BTreeMap::from([("x".into(), f64::NEG_INFINITY)]),
            d: (f64::INFINITY, 7),
            e: vec![
                Shape::Circle(f64::INFINITY),
                Shape::Pair(-0.0, f64::NEG_INFINITY),
                Shape::Box {
                    w: f64::INFINITY,
                    h: 2.0,
                },
            ],
            f: Nest(f64::NEG_INFINITY),
            g: Some(Box::new(inner)),
        };
        let text = to_string(&v).unwrap();
        assert_eq!(text.matches("null").count(), 2, "only the Nones: {text}");
        assert_eq!(from_slice::<Everything>(text.as_bytes()).unwrap(), v);
        let nan: Vec<Option<f64>> =
            from_slice(to_string(&vec![Some(f64::NAN)]).unwrap().as_bytes()).unwrap();
        assert!(nan[0].unwrap().is_nan());
    }

    #[test]
    fn every_message_comes_back_bit_for_bit() {
        use shared_types::messages::*;
        let sample = SensorSample {
            seq: 7,
            stamp_ns: u64::MAX,
            t: 0.007,
            pose: [1.0, -0.0, f64::NAN],
            velocity: [f64::INFINITY, 2.5e-8, -3.0],
            wheel_speed: [1.0 / 3.0, f64::from_bits(0x7ff0_0000_0000_00ff)],
            wheel_accel: [0.0, 1e300],
            motor_torque: [-20.0, 20.0],
            flags: 3,
            reserved: 0,
        };
        let text = to_string(&sample).unwrap();
        // The form the recordings have always had: fields in order, compact.
        assert_eq!(
            text,
            r#"{"seq":7,"stamp_ns":18446744073709551615,"t":0.007,"pose":[1.0,-0.0,"NaN"],"velocity":["inf",2.5e-8,-3.0],"wheel_speed":[0.3333333333333333,"NaN:0x7ff00000000000ff"],"wheel_accel":[0.0,1e+300],"motor_torque":[-20.0,20.0],"flags":3,"reserved":0}"#
        );
        let back: SensorSample = from_slice(text.as_bytes()).unwrap();
        let bits = |s: &SensorSample| -> Vec<u64> {
            [s.t]
                .iter()
                .chain(&s.pose)
                .chain(&s.velocity)
                .chain(&s.wheel_speed)
                .chain(&s.wheel_accel)
                .chain(&s.motor_torque)
                .map(|x| x.to_bits())
                .collect()
        };
        assert_eq!(bits(&back), bits(&sample));
        assert_eq!((back.seq, back.stamp_ns, back.flags), (7, u64::MAX, 3));

        let status = PlannerStatus {
            goal_id: 3,
            reason: put_text("unreachable: \"rack\" is inside an obstacle\n"),
            ..PlannerStatus::default()
        };
        let text = to_string(&status).unwrap();
        assert_eq!(
            text,
            r#"{"goal_id":3,"stamp_ns":0,"plan_id":0,"state":0,"reserved":0,"join_t":0.0,"end_t":0.0,"reason":"unreachable: \"rack\" is inside an obstacle\n"}"#
        );
        assert_eq!(
            from_slice::<PlannerStatus>(text.as_bytes()).unwrap(),
            status
        );
        let cmd = TorqueCommand {
            seq: 1,
            torque: [1.25, -0.5],
            mode: MODE_SAFE_STOP,
            ..TorqueCommand::default()
        };
        assert_eq!(
            from_slice::<TorqueCommand>(to_string(&cmd).unwrap().as_bytes()).unwrap(),
            cmd
        );
        assert!(
            from_slice::<TorqueCommand>(br#"{"seq":1}"#).is_err(),
            "fields missing"
        );
        let estop = EStop {
            seq: 2,
            stamp_ns: 5,
            state: ESTOP_ENGAGED,
            sender_pid: 77,
        };
        let text = to_string(&estop).unwrap();
        assert_eq!(text, r#"{"seq":2,"stamp_ns":5,"state":1,"sender_pid":77}"#);
        assert_eq!(from_slice::<EStop>(text.as_bytes()).unwrap(), estop);
    }

    #[test]
    fn a_text_field_is_a_string_that_must_fit() {
        use shared_types::messages::*;
        let mut status = PlannerStatus::default();
        // Invalid UTF-8 is replaced; the text ends at the first NUL.
        status.reason[..4].copy_from_slice(&[b'a', 0xff, b'b', 0]);
        status.reason[5] = b'z';
        let text = to_string(&status).unwrap();
        assert!(text.ends_with("\"reason\":\"a\u{fffd}b\"}"), "{text}");
        let long = format!(
            r#"{{"goal_id":0,"stamp_ns":0,"plan_id":0,"state":0,"reserved":0,"join_t":0.0,"end_t":0.0,"reason":"{}"}}"#,
            "x".repeat(PLANNER_REASON_LEN + 1)
        );
        assert!(
            from_slice::<PlannerStatus>(long.as_bytes()).is_err(),
            "too long"
        );
        let full = long.replacen('x', "", 1);
        let back = from_slice::<PlannerStatus>(full.as_bytes()).unwrap();
        assert_eq!(get_text(&back.reason), "x".repeat(PLANNER_REASON_LEN));
        let nul = long.replace(&"x".repeat(PLANNER_REASON_LEN + 1), "a\\u0000b");
        assert!(
            from_slice::<PlannerStatus>(nul.as_bytes()).is_err(),
            "a NUL"
        );

        let goal = GoalRequest {
            id: 1,
            kind: GOAL_STATIONS,
            station_count: 2,
            stations: [
                put_text("press"),
                put_text("rack"),
                [0; GOAL_NAME_LEN],
                [0; GOAL_NAME_LEN],
                [0; GOAL_NAME_LEN],
                [0; GOAL_NAME_LEN],
                [0; GOAL_NAME_LEN],
                [0; GOAL_NAME_LEN],
            ],
            ..GoalRequest::default()
        };
        let text = to_string(&goal).unwrap();
        assert!(
            text.contains(r#""stations":["press","rack","","","","","",""]"#),
            "{text}"
        );
        assert_eq!(from_slice::<GoalRequest>(text.as_bytes()).unwrap(), goal);
        let seven = text.replace(r#",""]"#, "]");
        assert!(
            from_slice::<GoalRequest>(seven.as_bytes()).is_err(),
            "seven names"
        );
    }
}
