//! The JSON Schema of a recording's channel, generated from its message type
//! (`schemars`): the type's doc comment is the schema's description, each field's doc
//! comment its property's, so a field is described once, in the type.
//!
//! The schema's `title` is the message's versioned type name (the channel's schema
//! name, `WmrSensorSampleV1`). Subschemas are inlined (Foxglove's reader follows no
//! `$ref`), every object says `"additionalProperties": false` and a `u32` its maximum;
//! descriptions are plain text (one line per paragraph, no rustdoc link brackets).
//! Float fields say
//! `"type": "number"` although a non-finite value is a string (see [`super::codec`]):
//! Foxglove's schema reader accepts one type per field only, and the strings stand out
//! in its message view; the root description says so ([`NUMBERS_NOTE`]).

use schemars::generate::SchemaSettings;
use schemars::{JsonSchema, Schema};
use serde_json::Value;

/// What every root schema's description ends with.
pub const NUMBERS_NOTE: &str = "Floats are the shortest decimal that reads back to the same \
f64; non-finite values are the strings \"inf\", \"-inf\", \"NaN\" or \"NaN:0x<bits>\".";

/// The schema of `T`'s channel, titled `title`.
pub fn schema_of<T: JsonSchema>(title: &str) -> Value {
    let generator = SchemaSettings::draft2020_12()
        .with(|s| s.inline_subschemas = true)
        .into_generator();
    let mut schema: Schema = generator.into_root_schema_for::<T>();
    let description = schema
        .get("description")
        .and_then(Value::as_str)
        .map_or_else(
            || NUMBERS_NOTE.to_string(),
            |d| format!("{d} {NUMBERS_NOTE}"),
        );
    schema.insert("description".into(), description.into());
    schema.insert("title".into(), title.into());
    let mut value = schema.to_value();
    tidy(&mut value);
    value
}

/// Closes every object schema with properties (`"additionalProperties": false`), bounds
/// every `u32`, and makes every description plain text.
fn tidy(v: &mut Value) {
    match v {
        Value::Object(o) => {
            if o.contains_key("properties") && !o.contains_key("additionalProperties") {
                o.insert("additionalProperties".into(), false.into());
            }
            if o.get("format").and_then(Value::as_str) == Some("uint32") {
                o.entry("maximum").or_insert(u32::MAX.into());
            }
            if let Some(Value::String(d)) = o.get_mut("description") {
                *d = plain(d);
            }
            o.values_mut().for_each(tidy);
        }
        Value::Array(a) => a.iter_mut().for_each(tidy),
        _ => {}
    }
}

/// A doc comment as plain text: the lines of a paragraph joined, rustdoc's link
/// brackets (`` [`NAME`] ``) dropped.
fn plain(doc: &str) -> String {
    let paragraphs: Vec<String> = doc
        .split("\n\n")
        .map(|p| p.split('\n').map(str::trim).collect::<Vec<_>>().join(" "))
        .collect();
    paragraphs
        .join("\n\n")
        .replace("[`", "`")
        .replace("`]", "`")
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::plan::{PLAN_CHUNK_POINTS, PLAN_CHUNK_SCHEMA, PlanChunk};
    use shared_types::messages::*;

    /// Checks what Foxglove's JSON Schema reader accepts: an object with properties,
    /// each of one type of boolean/string/number/integer/object/array, arrays of a
    /// scalar or an object (never of arrays), recursively; and that every property is
    /// described and required, and no other is allowed.
    fn assert_foxglove_readable(schema: &Value, at: &str) {
        assert_eq!(schema["type"], "object", "{at}");
        assert_eq!(schema["additionalProperties"], false, "{at}");
        let props = schema["properties"].as_object().expect(at);
        assert!(!props.is_empty(), "{at}");
        let required: Vec<&str> = schema["required"]
            .as_array()
            .expect(at)
            .iter()
            .map(|r| r.as_str().unwrap())
            .collect();
        assert_eq!(required.len(), props.len(), "{at}: every field is required");
        for (name, p) in props {
            let at = format!("{at}.{name}");
            assert!(required.contains(&name.as_str()), "{at}");
            let described = p["description"].as_str().is_some_and(|d| !d.is_empty());
            assert!(described, "{at} has no description");
            match p["type"].as_str().expect(&at) {
                "number" | "integer" | "string" | "boolean" => {}
                "object" => assert_foxglove_readable(p, &at),
                "array" => match p["items"]["type"].as_str().expect(&at) {
                    "number" | "integer" | "string" | "boolean" => {}
                    "object" => assert_foxglove_readable(&p["items"], &at),
                    other => panic!("{at}: array of {other}"),
                },
                other => panic!("{at}: type {other}"),
            }
        }
    }

    fn check<T: JsonSchema + Named>() -> Value {
        let s = schema_of::<T>(T::TYPE_NAME);
        assert_eq!(s["title"], T::TYPE_NAME);
        assert_eq!(s["$schema"], "https://json-schema.org/draft/2020-12/schema");
        let d = s["description"].as_str().unwrap();
        assert!(
            d.ends_with(NUMBERS_NOTE) && d.len() > NUMBERS_NOTE.len() + 10,
            "{d}"
        );
        assert_foxglove_readable(&s, T::TYPE_NAME);
        s
    }

    #[test]
    fn every_schema_is_one_foxglove_reads_and_describes_every_field() {
        check::<SensorSample>();
        check::<TorqueCommand>();
        check::<DriverState>();
        check::<PlantTruth>();
        check::<ControllerStatus>();
        check::<RunControl>();
        check::<PlannerStatus>();
        check::<EStop>();
        check::<GoalRequest>();
        check::<RecorderAck>();
        let chunk = schema_of::<PlanChunk>(PLAN_CHUNK_SCHEMA);
        assert_foxglove_readable(&chunk, PLAN_CHUNK_SCHEMA);
        let d = chunk["description"].as_str().unwrap();
        assert!(d.contains(&format!("{PLAN_CHUNK_POINTS} points")), "{d}");
    }

    #[test]
    fn descriptions_are_plain_text() {
        assert_eq!(
            plain(
                "Samples in the plan (≤ [`TRAJECTORY_MAX_SAMPLES`]).\nNext line.\n\nNew `[x, y]`."
            ),
            "Samples in the plan (≤ `TRAJECTORY_MAX_SAMPLES`). Next line.\n\nNew `[x, y]`."
        );
        let chunk = schema_of::<PlanChunk>(PLAN_CHUNK_SCHEMA);
        let header = &chunk["properties"]["header"]["properties"];
        let d = header["join_t"]["description"].as_str().unwrap();
        assert!(!d.contains('\n'), "{d}");
        let d = header["sample_count"]["description"].as_str().unwrap();
        assert!(d.contains("(≤ `TRAJECTORY_MAX_SAMPLES`)"), "{d}");
    }

    #[test]
    fn schemas_state_the_field_shapes() {
        let s = check::<SensorSample>();
        let p = &s["properties"];
        assert_eq!(p["seq"]["type"], "integer");
        assert_eq!(p["seq"]["minimum"], 0);
        assert_eq!(p["flags"]["maximum"], u32::MAX);
        assert_eq!(p["t"]["type"], "number");
        assert_eq!(p["pose"]["type"], "array");
        assert_eq!(p["pose"]["items"]["type"], "number");
        assert_eq!(
            (
                p["pose"]["minItems"].as_u64(),
                p["pose"]["maxItems"].as_u64()
            ),
            (Some(3), Some(3))
        );
        assert!(
            p["wheel_speed"]["description"]
                .as_str()
                .unwrap()
                .contains("rad/s"),
            "units come from the doc comment"
        );
        let s = check::<PlannerStatus>();
        assert_eq!(s["properties"]["reason"]["type"], "string");
        let s = check::<GoalRequest>();
        assert_eq!(s["properties"]["stations"]["items"]["type"], "string");
        let chunk = schema_of::<PlanChunk>(PLAN_CHUNK_SCHEMA);
        let header = &chunk["properties"]["header"];
        assert_eq!(header["properties"]["plan_id"]["type"], "integer");
        let point = &chunk["properties"]["points"]["items"];
        assert_eq!(point["properties"]["v"]["maxItems"], 10);
    }
}
