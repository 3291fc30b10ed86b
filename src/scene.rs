//! The recording's scene channel (issue 8, DESIGN 5.7): the mission as Foxglove's 3D panel draws it,
//! in Foxglove's own schema (`foxglove.SceneUpdate`, JSON; `schemas/foxglove/SceneUpdate.json` is its
//! JSON Schema, from the MIT-licensed `@foxglove/schemas` 2.1.0).
//!
//! Built from the messages as they are recorded, one small update per message that moves something, in
//! frame `map` (the mission's local frame: x east, y north, metres):
//! - `vehicle/<node>`: each vehicle's true position (the beacon orange, the AUVs blue), labelled;
//! - `estimate/<auv>`: each localizer's estimate (green) and its 1-σ error ellipse, from the estimate's
//!   covariance;
//! - `beacon-path/<n>`: the beacon's path, one segment per truth after the first, kept for good;
//! - `ping/<seq>`: each ping as rays from where the beacon sent it to every AUV's true position then
//!   (a dot where it was sent, before any AUV's truth is known), shown for [`PING_SHOWN_S`] of
//!   mission time.

use std::collections::BTreeMap;

use serde::Serialize;
use serde_json::Value;
use wire::keys::Key;

/// The scene channel's topic.
pub const TOPIC: &str = "/scene";

/// The schema's name (Foxglove recognises its own by name).
pub const SCHEMA_NAME: &str = "foxglove.SceneUpdate";

/// Foxglove's JSON Schema of a `SceneUpdate`.
pub const SCHEMA: &str = include_str!("../schemas/foxglove/SceneUpdate.json");

/// The frame every entity is in.
pub const FRAME: &str = "map";

/// How long (mission time) a ping's rays stay on the scene.
pub const PING_SHOWN_S: f64 = 3.0;

/// How far (m) a vehicle moves before it is drawn again.
const MIN_MOVE_M: f64 = 1.0;

/// Points of an error ellipse.
const ELLIPSE_POINTS: usize = 32;

// Foxglove's types, as far as the scene uses them: typed, so that an update is written straight to
// JSON text (a `json!` tree of the same cost half the recording's time, measured with `cargo bench
// --bench recording`). Field names and order are the schema's.

#[derive(Clone, Copy, Debug, Serialize)]
struct Time {
    sec: u64,
    nsec: u64,
}

#[derive(Clone, Copy, Debug, Serialize)]
struct Duration {
    sec: i64,
    nsec: i64,
}

#[derive(Clone, Copy, Debug, Serialize)]
struct Vector3 {
    x: f64,
    y: f64,
    z: f64,
}

#[derive(Clone, Copy, Debug, Serialize)]
struct Quaternion {
    x: f64,
    y: f64,
    z: f64,
    w: f64,
}

#[derive(Clone, Copy, Debug, Serialize)]
struct Pose {
    position: Vector3,
    orientation: Quaternion,
}

#[derive(Clone, Copy, Debug, Serialize)]
struct Color {
    r: f64,
    g: f64,
    b: f64,
    a: f64,
}

#[derive(Clone, Debug, Serialize)]
struct SpherePrimitive {
    pose: Pose,
    size: Vector3,
    color: Color,
}

#[derive(Clone, Debug, Serialize)]
struct LinePrimitive {
    /// 0 a strip, 1 a loop, 2 a list of segments.
    #[serde(rename = "type")]
    kind: u8,
    pose: Pose,
    thickness: f64,
    scale_invariant: bool,
    points: Vec<Vector3>,
    color: Color,
    colors: [Color; 0],
    indices: [u32; 0],
}

#[derive(Clone, Debug, Serialize)]
struct TextPrimitive {
    pose: Pose,
    billboard: bool,
    font_size: f64,
    scale_invariant: bool,
    color: Color,
    text: String,
}

/// A primitive kind the scene does not draw: always empty.
type Unused = [u8; 0];

/// One thing on the scene (`foxglove.SceneEntity`).
#[derive(Clone, Debug, Serialize)]
pub struct SceneEntity {
    timestamp: Time,
    frame_id: &'static str,
    id: String,
    lifetime: Duration,
    frame_locked: bool,
    metadata: Unused,
    arrows: Unused,
    cubes: Unused,
    spheres: Vec<SpherePrimitive>,
    cylinders: Unused,
    lines: Vec<LinePrimitive>,
    triangles: Unused,
    texts: Vec<TextPrimitive>,
    models: Unused,
}

/// A message of the scene channel (`foxglove.SceneUpdate`).
#[derive(Clone, Debug, Serialize)]
pub struct SceneUpdate {
    deletions: Unused,
    entities: Vec<SceneEntity>,
}

/// The scene so far: what later updates need of earlier messages.
#[derive(Debug, Default)]
pub struct Scene {
    truths: BTreeMap<String, [f64; 2]>,
    beacon_last: Option<[f64; 2]>,
    path_segments: u64,
}

/// Positions are drawn to the centimetre: enough for a picture, and a third of the file.
fn cm(x: f64) -> f64 {
    (x * 100.0).round() / 100.0
}

fn point(p: [f64; 2]) -> Vector3 {
    Vector3 {
        x: cm(p[0]),
        y: cm(p[1]),
        z: 0.0,
    }
}

fn pose(p: [f64; 2]) -> Pose {
    Pose {
        position: point(p),
        orientation: Quaternion {
            x: 0.0,
            y: 0.0,
            z: 0.0,
            w: 1.0,
        },
    }
}

const fn color(r: f64, g: f64, b: f64, a: f64) -> Color {
    Color { r, g, b, a }
}

const BEACON_COLOR: Color = color(1.0, 0.55, 0.0, 1.0);
const AUV_COLOR: Color = color(0.2, 0.5, 1.0, 1.0);
const ESTIMATE_COLOR: Color = color(0.1, 0.85, 0.3, 1.0);
const ELLIPSE_COLOR: Color = color(0.1, 0.85, 0.3, 0.9);
const PATH_COLOR: Color = color(1.0, 0.55, 0.0, 0.8);
const RAY_COLOR: Color = color(1.0, 0.9, 0.2, 0.9);
const LABEL_COLOR: Color = color(1.0, 1.0, 1.0, 1.0);

/// An entity with no primitives yet.
fn entity(t_ns: u64, id: String, lifetime_s: f64) -> SceneEntity {
    SceneEntity {
        timestamp: Time {
            sec: t_ns / 1_000_000_000,
            nsec: t_ns % 1_000_000_000,
        },
        frame_id: FRAME,
        id,
        lifetime: Duration {
            sec: lifetime_s.trunc() as i64,
            nsec: (lifetime_s.fract() * 1e9).round() as i64,
        },
        frame_locked: false,
        metadata: [],
        arrows: [],
        cubes: [],
        spheres: Vec::new(),
        cylinders: [],
        lines: Vec::new(),
        triangles: [],
        texts: Vec::new(),
        models: [],
    }
}

fn sphere(p: [f64; 2], size_m: f64, color: Color) -> SpherePrimitive {
    SpherePrimitive {
        pose: pose(p),
        size: Vector3 {
            x: size_m,
            y: size_m,
            z: size_m,
        },
        color,
    }
}

fn line(
    kind: u8,
    points: impl IntoIterator<Item = [f64; 2]>,
    thickness_px: f64,
    color: Color,
) -> LinePrimitive {
    LinePrimitive {
        kind,
        pose: pose([0.0, 0.0]),
        thickness: thickness_px,
        scale_invariant: true,
        points: points.into_iter().map(point).collect(),
        color,
        colors: [],
        indices: [],
    }
}

fn label(p: [f64; 2], text: &str) -> TextPrimitive {
    TextPrimitive {
        pose: pose([p[0], p[1] + 12.0]),
        billboard: true,
        font_size: 14.0,
        scale_invariant: true,
        color: LABEL_COLOR,
        text: text.to_owned(),
    }
}

/// The 1-σ ellipse of the covariance `[xx, xy, yy]` around `centre`.
pub fn ellipse(centre: [f64; 2], covariance: [f64; 3]) -> Vec<[f64; 2]> {
    let [xx, xy, yy] = covariance;
    let mean = (xx + yy) / 2.0;
    let spread = (((xx - yy) / 2.0).powi(2) + xy * xy).sqrt();
    let major = (mean + spread).max(0.0).sqrt();
    let minor = (mean - spread).max(0.0).sqrt();
    let angle = 0.5 * (2.0 * xy).atan2(xx - yy);
    let (s, c) = angle.sin_cos();
    (0..ELLIPSE_POINTS)
        .map(|i| {
            let t = i as f64 / ELLIPSE_POINTS as f64 * std::f64::consts::TAU;
            let (u, v) = (major * t.cos(), minor * t.sin());
            [centre[0] + u * c - v * s, centre[1] + u * s + v * c]
        })
        .collect()
}

fn update(entities: Vec<SceneEntity>) -> SceneUpdate {
    SceneUpdate {
        deletions: [],
        entities,
    }
}

impl Scene {
    /// The scene update (its time and the update) that a message on `key` brings, if it moves
    /// anything. `json` is the message's JSON form ([`wire::json::decode_json`]).
    pub fn on_message(&mut self, key: &Key<'_>, json: &Value) -> Option<(u64, SceneUpdate)> {
        let t_ns = json["header"]["t_ns"].as_u64()?;
        let xy = |v: &Value| -> Option<[f64; 2]> { Some([v[0].as_f64()?, v[1].as_f64()?]) };
        match key {
            Key::Truth(node) => {
                let p = xy(&json["position_m"])?;
                // A vehicle that moved less than a metre since it was last drawn is not drawn again
                // (world-sim also publishes the beacon's truth at each ping, a moment after the step).
                if self
                    .truths
                    .get(*node)
                    .is_some_and(|q| (q[0] - p[0]).hypot(q[1] - p[1]) < MIN_MOVE_M)
                {
                    return None;
                }
                self.truths.insert((*node).to_owned(), p);
                let beacon = *node == wire::table::BEACON;
                let mut vehicle = entity(t_ns, format!("vehicle/{node}"), 0.0);
                vehicle.spheres.push(if beacon {
                    sphere(p, 10.0, BEACON_COLOR)
                } else {
                    sphere(p, 8.0, AUV_COLOR)
                });
                vehicle.texts.push(label(p, node));
                let mut entities = vec![vehicle];
                if beacon {
                    if let Some(last) = self.beacon_last.filter(|l| *l != p) {
                        let mut segment =
                            entity(t_ns, format!("beacon-path/{}", self.path_segments), 0.0);
                        segment.lines.push(line(2, [last, p], 2.0, PATH_COLOR));
                        self.path_segments += 1;
                        entities.push(segment);
                    }
                    self.beacon_last = Some(p);
                }
                Some((t_ns, update(entities)))
            }
            Key::Estimate(auv) => {
                let p = xy(&json["position_m"])?;
                let c = &json["covariance_m2"];
                let covariance = [c[0].as_f64()?, c[1].as_f64()?, c[2].as_f64()?];
                let mut e = entity(t_ns, format!("estimate/{auv}"), 0.0);
                e.spheres.push(sphere(p, 4.0, ESTIMATE_COLOR));
                e.lines
                    .push(line(1, ellipse(p, covariance), 2.0, ELLIPSE_COLOR));
                Some((t_ns, update(vec![e])))
            }
            Key::AcousticTx(node) if *node == wire::table::BEACON => {
                let ping = &json["frame"]["Ping"];
                if ping.is_null() {
                    return None;
                }
                let from = xy(&ping["position_cm"]).map(|p| [p[0] / 100.0, p[1] / 100.0])?;
                let mut rays = Vec::new();
                for (node, p) in &self.truths {
                    if node != wire::table::BEACON {
                        rays.extend([from, *p]);
                    }
                }
                let mut e = entity(
                    t_ns,
                    format!("ping/{}", ping["seq"].as_u64().unwrap_or(0)),
                    PING_SHOWN_S,
                );
                if rays.is_empty() {
                    // No AUV's truth heard yet: a recorder may get the first ping before the first
                    // truths (they come from other processes). The ping is drawn where it was sent.
                    e.spheres.push(sphere(from, 6.0, RAY_COLOR));
                } else {
                    e.lines.push(line(2, rays, 1.5, RAY_COLOR));
                }
                Some((t_ns, update(vec![e])))
            }
            _ => None,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    /// Checks `value` against the parts of JSON Schema that Foxglove's schema uses: types, required
    /// properties, items, constants of a `oneOf`.
    fn check(schema: &Value, value: &Value, at: &str) {
        if let Some(options) = schema["oneOf"].as_array() {
            assert!(
                options.iter().any(|o| o["const"] == *value),
                "{at}: {value} is none of {options:?}"
            );
            return;
        }
        match schema["type"].as_str() {
            Some("object") => {
                let object = value
                    .as_object()
                    .unwrap_or_else(|| panic!("{at}: not an object"));
                for r in schema["required"].as_array().into_iter().flatten() {
                    let r = r.as_str().unwrap();
                    assert!(object.contains_key(r), "{at}: no `{r}`");
                }
                for (k, v) in object {
                    let property = &schema["properties"][k];
                    assert!(!property.is_null(), "{at}: `{k}` is not in the schema");
                    check(property, v, &format!("{at}.{k}"));
                }
            }
            Some("array") => {
                for (i, v) in value
                    .as_array()
                    .unwrap_or_else(|| panic!("{at}: not an array"))
                    .iter()
                    .enumerate()
                {
                    check(&schema["items"], v, &format!("{at}[{i}]"));
                }
            }
            Some("number") => assert!(value.is_number(), "{at}: not a number"),
            Some("integer") => {
                assert!(value.is_i64() || value.is_u64(), "{at}: not an integer")
            }
            Some("string") => assert!(value.is_string(), "{at}: not a string"),
            Some("boolean") => assert!(value.is_boolean(), "{at}: not a boolean"),
            other => panic!("{at}: schema type {other:?} not handled"),
        }
    }

    #[test]
    fn vehicles_estimates_path_and_pings_are_foxglove_scene_updates() {
        let schema: Value = serde_json::from_str(SCHEMA).unwrap();
        assert_eq!(schema["title"], SCHEMA_NAME);
        let mut scene = Scene::default();
        let truth = |t_ns: u64, x: f64| json!({"header": {"t_ns": t_ns, "seq": 0}, "position_m": [x, 2.0], "velocity_mps": [1.0, 0.0]});
        let mut updates = vec![
            scene.on_message(&Key::Truth("auv1"), &truth(0, 100.0)),
            scene.on_message(&Key::Truth("beacon"), &truth(0, 0.0)),
            scene.on_message(&Key::Truth("beacon"), &truth(10_000_000_000, 15.0)),
            scene.on_message(
                &Key::Estimate("auv1"),
                &json!({"header": {"t_ns": 10_500_000_000u64, "seq": 1}, "position_m": [101.0, 3.0],
                        "covariance_m2": [4.0, 0.0, 1.0], "ranges_accepted": 1, "ranges_rejected": 0}),
            ),
            scene.on_message(
                &Key::AcousticTx("beacon"),
                &json!({"header": {"t_ns": 10_000_000_000u64, "seq": 1}, "from": 0, "frame_hex": "",
                        "frame": {"Ping": {"beacon": 0, "seq": 1, "tx_time_us": 10_000_000u64,
                                           "position_cm": [1500, 200], "velocity_cm_s": [150, 0]}},
                        "frame_error": null}),
            ),
        ];
        // The beacon a moment later, 0.2 m on: not drawn again.
        assert!(scene
            .on_message(&Key::Truth("beacon"), &truth(10_100_000_000, 15.2))
            .is_none());
        // A localizer's frame is no ping: nothing to draw.
        assert!(scene
            .on_message(
                &Key::AcousticTx("auv1"),
                &json!({"header": {"t_ns": 1, "seq": 1}, "frame": {"Report": {}}})
            )
            .is_none());
        let updates: Vec<(u64, Value)> = updates
            .drain(..)
            .map(|u| {
                let (t, u) = u.unwrap();
                (t, serde_json::to_value(&u).unwrap())
            })
            .collect();
        for (t, u) in &updates {
            check(&schema, u, &format!("update at {t}"));
        }
        let ids: Vec<Vec<&str>> = updates
            .iter()
            .map(|(_, u)| {
                u["entities"]
                    .as_array()
                    .unwrap()
                    .iter()
                    .map(|e| e["id"].as_str().unwrap())
                    .collect()
            })
            .collect();
        assert_eq!(
            ids,
            vec![
                vec!["vehicle/auv1"],
                vec!["vehicle/beacon"],
                vec!["vehicle/beacon", "beacon-path/0"],
                vec!["estimate/auv1"],
                vec!["ping/1"],
            ]
        );
        // The ping's ray goes from where the beacon sent it to the AUV.
        let ray = &updates[4].1["entities"][0]["lines"][0]["points"];
        assert_eq!(ray[0]["x"], 15.0);
        assert_eq!(ray[1]["x"], 100.0);
        assert_eq!(updates[4].1["entities"][0]["lifetime"]["sec"], 3);
    }

    #[test]
    fn a_ping_heard_before_any_auvs_truth_is_drawn_where_it_was_sent() {
        let mut scene = Scene::default();
        let ping = json!({"header": {"t_ns": 0, "seq": 0}, "from": 0,
                          "frame": {"Ping": {"beacon": 0, "seq": 0, "tx_time_us": 0,
                                             "position_cm": [1500, 200], "velocity_cm_s": [150, 0]}},
                          "frame_error": null});
        let (_, update) = scene
            .on_message(&Key::AcousticTx("beacon"), &ping)
            .expect("every ping is drawn");
        let update = serde_json::to_value(&update).unwrap();
        let e = &update["entities"][0];
        assert_eq!(e["id"], "ping/0");
        assert_eq!(
            e["lines"].as_array().map_or(0, Vec::len),
            0,
            "no AUV to draw a ray to"
        );
        assert_eq!(e["spheres"][0]["pose"]["position"]["x"], 15.0);
        check(
            &serde_json::from_str(SCHEMA).unwrap(),
            &update,
            "the ping's update",
        );
    }

    #[test]
    fn an_error_ellipse_has_the_covariance_axes() {
        // 2 m east-west, 1 m north-south.
        let e = ellipse([10.0, 20.0], [4.0, 0.0, 1.0]);
        assert!((e[0][0] - 12.0).abs() < 1e-12 && (e[0][1] - 20.0).abs() < 1e-12);
        let quarter = e[ELLIPSE_POINTS / 4];
        assert!((quarter[0] - 10.0).abs() < 1e-9 && (quarter[1] - 21.0).abs() < 1e-12);
        // Rotated 45°: the major axis along x = y.
        let e = ellipse([0.0, 0.0], [2.5, 1.5, 2.5]);
        assert!((e[0][0] - 2f64.sqrt()).abs() < 1e-12 && (e[0][1] - 2f64.sqrt()).abs() < 1e-12);
    }
}
