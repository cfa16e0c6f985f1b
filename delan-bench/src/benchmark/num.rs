//! Floats that survive a JSON round trip. serde_json writes NaN and +-inf as `null`, which
//! reads back as an error into `f64` and as "absent" into `Option<f64>`: a failed run's NaN
//! or a diverged rollout's infinity would be lost or unreadable when a shard's stored item
//! is merged. These write a non-finite value as the string `"NaN"`, `"inf"` or `"-inf"`
//! (finite values as numbers, bit for bit) and read both forms back.
use serde::{Deserialize, Deserializer, Serialize, Serializer};

#[derive(Serialize, Deserialize)]
#[serde(untagged)]
enum Num {
    F(f64),
    S(String),
}

fn wrap(x: f64) -> Num {
    if x.is_finite() {
        Num::F(x)
    } else if x.is_nan() {
        Num::S("NaN".into())
    } else if x > 0.0 {
        Num::S("inf".into())
    } else {
        Num::S("-inf".into())
    }
}

fn unwrap<E: serde::de::Error>(n: Num) -> Result<f64, E> {
    match n {
        Num::F(x) => Ok(x),
        Num::S(s) => match s.as_str() {
            "NaN" => Ok(f64::NAN),
            "inf" => Ok(f64::INFINITY),
            "-inf" => Ok(f64::NEG_INFINITY),
            other => Err(E::custom(format!("'{other}' is not a number"))),
        },
    }
}

/// `#[serde(with = "num::one")]` on an `f64`.
pub mod one {
    use super::*;
    pub fn serialize<S: Serializer>(x: &f64, s: S) -> Result<S::Ok, S::Error> {
        wrap(*x).serialize(s)
    }
    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
        unwrap(Num::deserialize(d)?)
    }
}

/// `#[serde(with = "num::many")]` on a `Vec<f64>`.
pub mod many {
    use super::*;
    pub fn serialize<S: Serializer>(x: &[f64], s: S) -> Result<S::Ok, S::Error> {
        x.iter().map(|v| wrap(*v)).collect::<Vec<_>>().serialize(s)
    }
    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Vec<f64>, D::Error> {
        Vec::<Num>::deserialize(d)?
            .into_iter()
            .map(unwrap)
            .collect()
    }
}

/// `#[serde(default, with = "num::maybe")]` on an `Option<f64>` (`null`: absent).
pub mod maybe {
    use super::*;
    pub fn serialize<S: Serializer>(x: &Option<f64>, s: S) -> Result<S::Ok, S::Error> {
        x.map(wrap).serialize(s)
    }
    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Option<f64>, D::Error> {
        Option::<Num>::deserialize(d)?.map(unwrap).transpose()
    }
}

/// `#[serde(default, with = "num::maybe_many")]` on an `Option<Vec<f64>>`.
pub mod maybe_many {
    use super::*;
    pub fn serialize<S: Serializer>(x: &Option<Vec<f64>>, s: S) -> Result<S::Ok, S::Error> {
        x.as_ref()
            .map(|v| v.iter().map(|y| wrap(*y)).collect::<Vec<_>>())
            .serialize(s)
    }
    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Option<Vec<f64>>, D::Error> {
        Option::<Vec<Num>>::deserialize(d)?
            .map(|v| v.into_iter().map(unwrap).collect())
            .transpose()
    }
}

#[cfg(test)]
mod tests {
    #[derive(Debug, serde::Serialize, serde::Deserialize)]
    struct T {
        #[serde(with = "super::one")]
        a: f64,
        #[serde(with = "super::many")]
        b: Vec<f64>,
        #[serde(default, with = "super::maybe")]
        c: Option<f64>,
        #[serde(default, with = "super::maybe_many")]
        d: Option<Vec<f64>>,
    }

    #[test]
    fn non_finite_values_round_trip_and_finite_ones_stay_numbers() {
        let t = T {
            a: f64::NAN,
            b: vec![0.1, f64::INFINITY, f64::NEG_INFINITY, 1e-300],
            c: Some(f64::INFINITY),
            d: Some(vec![f64::NAN, 2.5]),
        };
        let text = serde_json::to_string(&t).unwrap();
        assert_eq!(
            text,
            r#"{"a":"NaN","b":[0.1,"inf","-inf",1e-300],"c":"inf","d":["NaN",2.5]}"#
        );
        let back: T = serde_json::from_str(&text).unwrap();
        assert!(back.a.is_nan());
        assert_eq!(back.b[..3], [0.1, f64::INFINITY, f64::NEG_INFINITY]);
        assert_eq!(back.b[3].to_bits(), 1e-300f64.to_bits());
        assert_eq!(back.c, Some(f64::INFINITY));
        let none: T = serde_json::from_str(r#"{"a":1,"b":[],"c":null}"#).unwrap();
        assert_eq!((none.c, none.d), (None, None));
        assert!(serde_json::from_str::<T>(r#"{"a":"many","b":[]}"#).is_err());
    }
}
