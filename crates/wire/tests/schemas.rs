//! `schemas/` holds the JSON Schema of every message's JSON form (what `navstack echo` prints and
//! recordings hold), generated from the Rust types. This test fails when a type changed and the files
//! did not: regenerate them with `NAVSTACK_BLESS=1 cargo test -p wire --test schemas` and commit.

use std::path::PathBuf;

use serde_json::Value;
use wire::acoustic::{AcousticFrame, ErrorReport};
use wire::channel::Transmit;
use wire::nav::Estimate;
use wire::{encode, Header};

fn dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../schemas")
}

#[test]
fn the_schemas_in_the_repository_are_those_of_the_types() {
    let bless = std::env::var_os("NAVSTACK_BLESS").is_some();
    let mut stale = Vec::new();
    let mut names = Vec::new();
    for (name, schema) in wire::json::schemas() {
        let path = dir().join(format!("{name}.json"));
        let text = serde_json::to_string_pretty(&schema).unwrap() + "\n";
        names.push(format!("{name}.json"));
        if bless {
            std::fs::write(&path, &text).unwrap();
        } else if std::fs::read_to_string(&path).ok().as_deref() != Some(text.as_str()) {
            stale.push(path.display().to_string());
        }
    }
    assert!(
        stale.is_empty(),
        "out of date (regenerate with NAVSTACK_BLESS=1 cargo test -p wire --test schemas): {stale:?}"
    );
    let mut on_disk: Vec<String> = std::fs::read_dir(dir())
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.ends_with(".json"))
        .collect();
    on_disk.sort();
    names.sort();
    assert_eq!(on_disk, names, "schemas/ holds exactly one file per type");
}

/// Every field of `json` is in `schema`'s properties, and every required property is in `json`.
fn fits(schema: &Value, json: &Value, root: &Value) {
    let schema = match schema.get("$ref").and_then(Value::as_str) {
        Some(r) => {
            let name = r.rsplit('/').next().unwrap();
            &root["definitions"][name]
        }
        None => schema,
    };
    let Some(object) = json.as_object() else {
        return;
    };
    let Some(properties) = schema["properties"].as_object() else {
        return;
    };
    for (k, v) in object {
        let property = properties
            .get(k)
            .unwrap_or_else(|| panic!("`{k}` is not in the schema {schema}"));
        fits(property, v, root);
    }
    for r in schema["required"].as_array().into_iter().flatten() {
        assert!(object.contains_key(r.as_str().unwrap()), "`{r}` missing");
    }
}

#[test]
fn a_messages_json_has_the_fields_its_schema_names() {
    let schemas = wire::json::schemas();
    let schema = |name: &str| {
        serde_json::to_value(&schemas.iter().find(|(n, _)| *n == name).unwrap().1).unwrap()
    };
    let estimate = Estimate {
        header: Header { t_ns: 1, seq: 2 },
        position_m: [1.0, 2.0],
        covariance_m2: [1.0, 0.5, 2.0],
        ranges_accepted: 3,
        ranges_rejected: 0,
    };
    let d = wire::json::decode_json("navstack/m/auv/a/estimate", &encode(&estimate)).unwrap();
    let s = schema("Estimate");
    fits(&s, &d.json, &s);

    let tx = Transmit {
        header: Header { t_ns: 1, seq: 2 },
        from: 1,
        frame: encode(&AcousticFrame::Report(ErrorReport {
            auv: 1,
            seq: 2,
            time_us: 3,
            position_cm: [4, 5],
            minor_sigma_cm: 6,
            major_sigma_cm: 7,
            minor_axis_angle: 8,
        })),
    };
    let d = wire::json::decode_json("navstack/m/acoustic/tx/a", &encode(&tx)).unwrap();
    let s = schema("Transmit");
    fits(&s, &d.json, &s);

    let mut tally = wire::json::Tally::default();
    let line = wire::json::Line::of("navstack/m/acoustic/tx/a", &encode(&tx), None, &mut tally);
    let s = schema("Line");
    fits(&s, &serde_json::to_value(&line).unwrap(), &s);
}
