//! Fixed-size arrays in config files, read strictly: serde's `[T; N]` reads N
//! elements and the TOML deserializer does not complain about more, so
//! `link-lengths-m = [0.4, 0.36, 0.32, 7.0]` would silently lose the 7.0. These
//! helpers (`#[serde(deserialize_with = "...")]`) refuse any other length.

use serde::de::{Deserialize, Deserializer, Error};

/// An array of exactly `K` elements.
pub fn array<'de, D, T, const K: usize>(d: D) -> Result<[T; K], D::Error>
where
    D: Deserializer<'de>,
    T: Deserialize<'de>,
{
    let v: Vec<T> = Vec::deserialize(d)?;
    let n = v.len();
    v.try_into().map_err(|_| D::Error::invalid_length(n, &exactly(K).as_str()))
}

/// An optional array of exactly `K` elements (use with `#[serde(default)]`).
pub fn option_array<'de, D, T, const K: usize>(d: D) -> Result<Option<[T; K]>, D::Error>
where
    D: Deserializer<'de>,
    T: Deserialize<'de>,
{
    match Option::<Vec<T>>::deserialize(d)? {
        None => Ok(None),
        Some(v) => {
            let n = v.len();
            v.try_into().map(Some).map_err(|_| D::Error::invalid_length(n, &exactly(K).as_str()))
        }
    }
}

fn exactly(k: usize) -> String {
    format!("an array of length {k}")
}

#[cfg(test)]
mod tests {
    #[derive(Debug, serde::Deserialize)]
    struct S {
        #[serde(deserialize_with = "super::array")]
        a: [f64; 3],
        #[serde(default, deserialize_with = "super::option_array")]
        b: Option<[f64; 2]>,
    }

    #[test]
    fn exact_lengths_are_accepted_and_others_refused() {
        let s: S = toml::from_str("a = [1.0, 2.0, 3.0]\nb = [4.0, 5.0]").unwrap();
        assert_eq!((s.a, s.b), ([1.0, 2.0, 3.0], Some([4.0, 5.0])));
        let s: S = toml::from_str("a = [1.0, 2.0, 3.0]").unwrap();
        assert_eq!(s.b, None);
        for bad in ["a = [1.0, 2.0, 3.0, 4.0]", "a = [1.0, 2.0]", "a = [1.0, 2.0, 3.0]\nb = [1.0, 2.0, 3.0]"] {
            let e = toml::from_str::<S>(bad).unwrap_err().to_string();
            assert!(e.contains("expected an array of length"), "{bad}: {e}");
        }
    }
}
