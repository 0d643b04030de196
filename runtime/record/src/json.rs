//! Contract messages as JSON with a JSON Schema each: what the MCAP channels carry.
//!
//! Every field of a contract type becomes a JSON property of the same name; numbers keep
//! their exact value (an `f32` is written as the shortest decimal that reads back to the same
//! `f32`; NaN, +∞ and −∞, which JSON cannot write as numbers, as the strings `"NaN"`,
//! `"Infinity"`, `"-Infinity"`), so [`JsonRecord::from_json`] restores the values that were
//! published — which is what `doggy-rt replay` needs. A few fields get a readable twin for Foxglove's plots and
//! tables (`task` for a [`TaskTiming`]'s name bytes, `cause_name` for a [`SafetyStatus`]).

use doggy_contract::{
    CameraHeader, Command, GroundTruth, Imu, JointTargets, LowState, SafetyReset, SafetyStatus,
    Target, TaskTiming,
};
use serde_json::{json, Map, Value};

/// A value that maps to one JSON property.
pub trait Field: Sized {
    /// Its JSON Schema.
    fn schema() -> Value;
    /// Its JSON value.
    fn to_json(&self) -> Value;
    /// Read it back; `None` when the value has the wrong type or length.
    fn from_json(v: &Value) -> Option<Self>;
}

macro_rules! int_field {
    ($($t:ty),*) => {$(
        impl Field for $t {
            fn schema() -> Value {
                json!({ "type": "integer" })
            }
            fn to_json(&self) -> Value {
                json!(*self)
            }
            fn from_json(v: &Value) -> Option<Self> {
                v.as_u64().and_then(|x| <$t>::try_from(x).ok())
            }
        }
    )*};
}
int_field!(u8, u32, u64);

/// A float's JSON: the number, or — JSON has none for them — the strings `"NaN"`,
/// `"Infinity"`, `"-Infinity"` (JavaScript's names, which Foxglove shows as such), so a
/// non-finite value reads back as itself, not as a NaN standing in for an ∞.
fn float_json(v: f64, finite: Value) -> Value {
    if v.is_nan() {
        Value::from("NaN")
    } else if v == f64::INFINITY {
        Value::from("Infinity")
    } else if v == f64::NEG_INFINITY {
        Value::from("-Infinity")
    } else {
        finite
    }
}

/// A non-finite float from its JSON string (or `null`, what older recordings wrote for any
/// non-finite value).
fn non_finite(v: &Value) -> Option<f64> {
    match v {
        Value::Null => Some(f64::NAN),
        Value::String(s) => match s.as_str() {
            "NaN" => Some(f64::NAN),
            "Infinity" => Some(f64::INFINITY),
            "-Infinity" => Some(f64::NEG_INFINITY),
            _ => None,
        },
        _ => None,
    }
}

fn float_schema() -> Value {
    json!({
        "type": ["number", "string"],
        "description": "a number; NaN, Infinity and -Infinity as those strings"
    })
}

impl Field for f32 {
    fn schema() -> Value {
        float_schema()
    }
    fn to_json(&self) -> Value {
        // serde_json writes the shortest text that reads back to the same f32.
        float_json(f64::from(*self), json!(*self))
    }
    fn from_json(v: &Value) -> Option<Self> {
        match v {
            // Through the text, not through f64: "0.1" must become the f32 nearest 0.1.
            Value::Number(n) => n.to_string().parse().ok(),
            v => non_finite(v).map(|x| x as f32),
        }
    }
}

impl Field for f64 {
    fn schema() -> Value {
        float_schema()
    }
    fn to_json(&self) -> Value {
        float_json(*self, json!(*self))
    }
    fn from_json(v: &Value) -> Option<Self> {
        match v {
            Value::Number(_) => v.as_f64(),
            v => non_finite(v),
        }
    }
}

impl<T: Field + Copy + Default, const N: usize> Field for [T; N] {
    fn schema() -> Value {
        json!({ "type": "array", "items": T::schema(), "minItems": N, "maxItems": N })
    }
    fn to_json(&self) -> Value {
        Value::Array(self.iter().map(Field::to_json).collect())
    }
    fn from_json(v: &Value) -> Option<Self> {
        let a = v.as_array()?;
        if a.len() != N {
            return None;
        }
        let mut out = [T::default(); N];
        for (o, x) in out.iter_mut().zip(a) {
            *o = T::from_json(x)?;
        }
        Some(out)
    }
}

fn schema_of<T: Field>(_example: &T) -> Value {
    T::schema()
}

/// Implements [`Field`] for a contract struct from the list of its public fields (private
/// padding stays zero: it is not part of the JSON form).
macro_rules! record_struct {
    ($ty:ty { $($f:ident),* $(,)? }) => {
        impl Field for $ty {
            fn schema() -> Value {
                let mut props = Map::new();
                let example = <$ty>::default();
                $( props.insert(stringify!($f).into(), schema_of(&example.$f)); )*
                json!({ "type": "object", "properties": props })
            }
            fn to_json(&self) -> Value {
                let mut obj = Map::new();
                $( obj.insert(stringify!($f).into(), self.$f.to_json()); )*
                Value::Object(obj)
            }
            fn from_json(v: &Value) -> Option<Self> {
                let mut m = <$ty>::default();
                $( m.$f = Field::from_json(v.get(stringify!($f))?)?; )*
                Some(m)
            }
        }
    };
}

record_struct!(Imu { quat, gyro, accel });
record_struct!(LowState {
    seq,
    tick,
    stamp_ns,
    q,
    dq,
    tau_est,
    imu,
    foot_force,
    base_lin_vel,
    base_lin_vel_valid,
    damping
});
record_struct!(JointTargets {
    seq,
    stamp_ns,
    state_seq,
    state_stamp_ns,
    target_capture_ns,
    target_publish_ns,
    q,
    dq,
    kp,
    kd,
    tau_ff
});
record_struct!(CameraHeader {
    seq,
    capture_ns,
    ready_ns,
    publish_ns,
    width,
    height,
    fx,
    fy,
    cx,
    cy,
    depth_scale
});
record_struct!(Target {
    seq,
    capture_ns,
    publish_ns,
    frame_seq,
    position,
    confidence,
    detected
});
record_struct!(Command {
    seq,
    stamp_ns,
    vx,
    vy,
    yaw_rate,
    mode
});
record_struct!(TaskTiming {
    tick,
    release_ns,
    start_ns,
    end_ns,
    exec_ns,
    deadline_misses,
    skipped_releases,
    name
});
record_struct!(GroundTruth {
    seq,
    stamp_ns,
    sim_time_s,
    base_pos,
    base_quat,
    base_lin_vel_world,
    ball_pos,
    ball_vel,
    mouth_pos,
    ball_in_gripper,
    ball_in_camera,
    caught
});
record_struct!(SafetyStatus {
    seq,
    stamp_ns,
    tick,
    trip_tick,
    value,
    limit,
    trips,
    cause,
    joint,
    mode,
    latched,
    detail
});
record_struct!(SafetyReset { seq, stamp_ns });

/// A contract message recorded on its own channel.
pub trait JsonRecord: Field {
    /// Schema name in the MCAP file (`doggy.<Type>`).
    const SCHEMA_NAME: &'static str;
    /// The payload's own time stamp, ns (the MCAP `publish_time`); 0 when it has none.
    fn stamp_ns(&self) -> u64;
    /// Readable twins of coded fields, added to the JSON object (and their schema).
    fn annotate(&self, _obj: &mut Map<String, Value>) {}
    /// The schema of [`JsonRecord::annotate`]'s properties.
    fn annotate_schema(_props: &mut Map<String, Value>) {}

    /// The full JSON Schema document of the channel.
    fn json_schema() -> Value {
        let mut s = Self::schema();
        if let Some(props) = s.get_mut("properties").and_then(Value::as_object_mut) {
            Self::annotate_schema(props);
        }
        if let Some(obj) = s.as_object_mut() {
            obj.insert("title".into(), json!(Self::SCHEMA_NAME));
        }
        s
    }

    /// The JSON object written for one message.
    fn record_json(&self) -> Value {
        let mut v = self.to_json();
        if let Some(obj) = v.as_object_mut() {
            self.annotate(obj);
        }
        v
    }
}

impl JsonRecord for LowState {
    const SCHEMA_NAME: &'static str = "doggy.LowState";
    fn stamp_ns(&self) -> u64 {
        self.stamp_ns
    }
}
impl JsonRecord for JointTargets {
    const SCHEMA_NAME: &'static str = "doggy.JointTargets";
    fn stamp_ns(&self) -> u64 {
        self.stamp_ns
    }
}
impl JsonRecord for CameraHeader {
    const SCHEMA_NAME: &'static str = "doggy.CameraHeader";
    fn stamp_ns(&self) -> u64 {
        self.capture_ns
    }
}
impl JsonRecord for Target {
    const SCHEMA_NAME: &'static str = "doggy.Target";
    fn stamp_ns(&self) -> u64 {
        self.capture_ns
    }
}
impl JsonRecord for Command {
    const SCHEMA_NAME: &'static str = "doggy.Command";
    fn stamp_ns(&self) -> u64 {
        self.stamp_ns
    }
}
impl JsonRecord for TaskTiming {
    const SCHEMA_NAME: &'static str = "doggy.TaskTiming";
    fn stamp_ns(&self) -> u64 {
        self.release_ns
    }
    fn annotate(&self, obj: &mut Map<String, Value>) {
        obj.insert("task".into(), json!(self.name()));
        obj.insert(
            "wakeup_ns".into(),
            json!(self.start_ns.saturating_sub(self.release_ns)),
        );
    }
    fn annotate_schema(props: &mut Map<String, Value>) {
        props.insert("task".into(), json!({ "type": "string" }));
        props.insert("wakeup_ns".into(), json!({ "type": "integer" }));
    }
}
impl JsonRecord for GroundTruth {
    const SCHEMA_NAME: &'static str = "doggy.GroundTruth";
    fn stamp_ns(&self) -> u64 {
        self.stamp_ns
    }
}
impl JsonRecord for SafetyStatus {
    const SCHEMA_NAME: &'static str = "doggy.SafetyStatus";
    fn stamp_ns(&self) -> u64 {
        self.stamp_ns
    }
    fn annotate(&self, obj: &mut Map<String, Value>) {
        obj.insert("cause_name".into(), json!(self.cause().as_str()));
        obj.insert("detail_text".into(), json!(self.detail()));
    }
    fn annotate_schema(props: &mut Map<String, Value>) {
        props.insert("cause_name".into(), json!({ "type": "string" }));
        props.insert("detail_text".into(), json!({ "type": "string" }));
    }
}
impl JsonRecord for SafetyReset {
    const SCHEMA_NAME: &'static str = "doggy.SafetyReset";
    fn stamp_ns(&self) -> u64 {
        self.stamp_ns
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn messages_round_trip_bit_exactly() {
        let mut s = LowState::default();
        s.seq = 7;
        s.stamp_ns = 1_234_567_890_123;
        s.q[3] = 0.1;
        s.dq[11] = -1.0e-7;
        s.imu.quat = [0.99, 0.01, -0.02, 0.0001];
        s.damping = 2;
        let text = serde_json::to_string(&s.record_json()).unwrap();
        let back = LowState::from_json(&serde_json::from_str(&text).unwrap()).unwrap();
        assert_eq!(bytemuck::bytes_of(&back), bytemuck::bytes_of(&s));

        let mut t = TaskTiming::default();
        t.name[..2].copy_from_slice(b"pd");
        t.release_ns = 10;
        t.start_ns = 25;
        let v = t.record_json();
        assert_eq!(v["task"], "pd");
        assert_eq!(v["wakeup_ns"], 15);
        assert_eq!(TaskTiming::from_json(&v).unwrap(), t);
    }

    #[test]
    fn non_finite_floats_read_back_as_themselves() {
        let mut s = LowState::default();
        s.q[0] = f32::INFINITY;
        s.q[1] = f32::NEG_INFINITY;
        s.q[2] = f32::NAN;
        let text = serde_json::to_string(&s.record_json()).unwrap();
        assert!(
            text.contains("\"Infinity\"") && text.contains("\"-Infinity\""),
            "{text}"
        );
        let back = LowState::from_json(&serde_json::from_str(&text).unwrap()).unwrap();
        assert_eq!(back.q[0], f32::INFINITY);
        assert_eq!(back.q[1], f32::NEG_INFINITY);
        assert!(back.q[2].is_nan());
        // A recording from before: null was any non-finite value.
        assert!(f64::from_json(&Value::Null).unwrap().is_nan());
        assert_eq!(f64::from_json(&json!("-Infinity")), Some(f64::NEG_INFINITY));
        assert_eq!(f64::from_json(&json!("fast")), None);
    }

    #[test]
    fn a_wrong_length_or_type_is_refused() {
        let mut v = JointTargets::default().to_json();
        v["q"] = json!([1.0, 2.0]);
        assert!(JointTargets::from_json(&v).is_none());
        let mut v = Command::default().to_json();
        v["mode"] = json!("walk");
        assert!(Command::from_json(&v).is_none());
    }

    #[test]
    fn schemas_name_every_field() {
        let s = GroundTruth::json_schema();
        assert_eq!(s["title"], "doggy.GroundTruth");
        assert_eq!(s["properties"]["ball_in_camera"]["maxItems"], 3);
        let s = SafetyStatus::json_schema();
        assert_eq!(s["properties"]["cause_name"]["type"], "string");
        assert_eq!(s["properties"]["detail"]["maxItems"], 64);
    }
}
