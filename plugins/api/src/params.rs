//! Create parameters: the "key=value" lines a host passes to `create`, with typed getters
//! whose errors name the key. [`split_pair`] is the one `key=value` reader of poise: the
//! lines here, the daemon's config and control requests, and the CLI's `--param` use it.

use std::fmt;

use thiserror::Error;

/// Why parameters were refused; every message names the key, the line or the text.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum ParamError {
    /// One item is not `key=value` (no `=`, or an empty key).
    #[error("expected `key=value`, got `{0}`")]
    NotAPair(String),
    /// A line of [`Params::parse`] is not `key=value`.
    #[error("parameter line {line}: expected `key=value`, got `{text}`")]
    Syntax {
        /// 1-based line number.
        line: usize,
        /// The line, trimmed.
        text: String,
    },
    /// A key appears twice.
    #[error("parameter `{0}` is given twice")]
    Duplicate(String),
    /// A required key is absent.
    #[error("parameter `{0}` is required")]
    Missing(String),
    /// A value does not parse as its type.
    #[error("parameter `{key}`: expected {expected}, got `{value}`")]
    Invalid {
        /// The key.
        key: String,
        /// The value given.
        value: String,
        /// What was expected, e.g. "a finite number".
        expected: &'static str,
    },
    /// A value is not one of the allowed choices.
    #[error("parameter `{key}`: expected one of {choices}, got `{value}`")]
    NotAChoice {
        /// The key.
        key: String,
        /// The value given.
        value: String,
        /// The allowed values, comma-separated.
        choices: String,
    },
    /// A key the plugin does not know.
    #[error("unknown parameter `{key}` (known: {known})")]
    Unknown {
        /// The key given.
        key: String,
        /// The keys the plugin knows, comma-separated.
        known: String,
    },
}

/// Split one `key=value` item at its first `=`: key and value trimmed, the key non-empty;
/// the value may be empty or hold further `=`.
///
/// ```
/// use poise_plugin::params::{ParamError, split_pair};
/// assert_eq!(split_pair(" ts = 0.6 "), Ok(("ts", "0.6")));
/// assert_eq!(split_pair("expr=a=b"), Ok(("expr", "a=b")));
/// assert_eq!(split_pair("=1"), Err(ParamError::NotAPair("=1".into())));
/// ```
///
/// # Errors
/// [`ParamError::NotAPair`] when there is no `=` or the key is empty.
pub fn split_pair(item: &str) -> Result<(&str, &str), ParamError> {
    match item.split_once('=') {
        Some((key, value)) if !key.trim().is_empty() => Ok((key.trim(), value.trim())),
        _ => Err(ParamError::NotAPair(item.to_owned())),
    }
}

/// Parsed create parameters, in the order given.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Params {
    entries: Vec<(String, String)>,
}

impl Params {
    /// Parse "key=value" lines. Blank lines and lines starting with `#` are skipped; key and
    /// value are trimmed; the value may contain `=`; a repeated key is an error.
    ///
    /// # Errors
    /// [`ParamError::Syntax`] for a line without `=` or with an empty key,
    /// [`ParamError::Duplicate`] for a repeated key.
    pub fn parse(text: &str) -> Result<Self, ParamError> {
        let mut entries: Vec<(String, String)> = Vec::new();
        for (i, raw) in text.lines().enumerate() {
            let line = raw.trim();
            if line.is_empty() || line.starts_with('#') {
                continue;
            }
            let (key, value) = split_pair(line).map_err(|_| ParamError::Syntax {
                line: i + 1,
                text: line.to_owned(),
            })?;
            if entries.iter().any(|(k, _)| k == key) {
                return Err(ParamError::Duplicate(key.to_owned()));
            }
            entries.push((key.to_owned(), value.to_owned()));
        }
        Ok(Self { entries })
    }

    /// Build from pairs (host side); render with `to_string()` for `create`.
    pub fn from_pairs<K: Into<String>, V: Into<String>>(
        pairs: impl IntoIterator<Item = (K, V)>,
    ) -> Self {
        Self {
            entries: pairs
                .into_iter()
                .map(|(k, v)| (k.into(), v.into()))
                .collect(),
        }
    }

    /// True when no parameter is given.
    pub fn is_empty(&self) -> bool {
        self.entries.is_empty()
    }

    /// The keys in the order given.
    pub fn keys(&self) -> impl Iterator<Item = &str> {
        self.entries.iter().map(|(k, _)| k.as_str())
    }

    /// `(key, value)` pairs in the order given.
    pub fn iter(&self) -> impl Iterator<Item = (&str, &str)> {
        self.entries.iter().map(|(k, v)| (k.as_str(), v.as_str()))
    }

    /// The value of `key`, if given.
    pub fn get(&self, key: &str) -> Option<&str> {
        self.entries
            .iter()
            .find(|(k, _)| k == key)
            .map(|(_, v)| v.as_str())
    }

    /// Reject keys not in `known`, so a typo (`friction_bb=0`) is not silently ignored.
    ///
    /// # Errors
    /// [`ParamError::Unknown`] for the first unknown key.
    pub fn check_known(&self, known: &[&str]) -> Result<(), ParamError> {
        match self.keys().find(|k| !known.contains(k)) {
            None => Ok(()),
            Some(key) => Err(ParamError::Unknown {
                key: key.to_owned(),
                known: known.join(", "),
            }),
        }
    }

    /// A required finite number.
    ///
    /// # Errors
    /// [`ParamError::Missing`], or [`ParamError::Invalid`] for a value that is not a finite
    /// number.
    pub fn f64(&self, key: &str) -> Result<f64, ParamError> {
        self.f64_opt(key)?
            .ok_or_else(|| ParamError::Missing(key.to_owned()))
    }

    /// A finite number, or `default` when absent.
    ///
    /// # Errors
    /// [`ParamError::Invalid`] for a value that is not a finite number.
    pub fn f64_or(&self, key: &str, default: f64) -> Result<f64, ParamError> {
        Ok(self.f64_opt(key)?.unwrap_or(default))
    }

    fn f64_opt(&self, key: &str) -> Result<Option<f64>, ParamError> {
        let Some(value) = self.get(key) else {
            return Ok(None);
        };
        match value.parse::<f64>() {
            Ok(v) if v.is_finite() => Ok(Some(v)),
            _ => Err(invalid(key, value, "a finite number")),
        }
    }

    /// `true/false`, `on/off`, `yes/no`, `1/0` (case-insensitive), or `default` when absent.
    ///
    /// # Errors
    /// [`ParamError::Invalid`] for a value that is not one of the words above.
    pub fn bool_or(&self, key: &str, default: bool) -> Result<bool, ParamError> {
        let Some(value) = self.get(key) else {
            return Ok(default);
        };
        match value.to_ascii_lowercase().as_str() {
            "true" | "on" | "yes" | "1" => Ok(true),
            "false" | "off" | "no" | "0" => Ok(false),
            _ => Err(invalid(key, value, "true/false, on/off, yes/no or 1/0")),
        }
    }

    /// A non-negative integer, or `default` when absent.
    ///
    /// # Errors
    /// [`ParamError::Invalid`] for a value that is not a non-negative integer.
    pub fn u64_or(&self, key: &str, default: u64) -> Result<u64, ParamError> {
        let Some(value) = self.get(key) else {
            return Ok(default);
        };
        value
            .parse::<u64>()
            .map_err(|_| invalid(key, value, "a non-negative integer"))
    }

    /// One of `choices`, or `default` when absent.
    ///
    /// # Errors
    /// [`ParamError::NotAChoice`] for a value outside `choices`.
    pub fn choice_or<'a>(
        &'a self,
        key: &str,
        choices: &[&'static str],
        default: &'static str,
    ) -> Result<&'a str, ParamError> {
        let Some(value) = self.get(key) else {
            return Ok(default);
        };
        if choices.contains(&value) {
            Ok(value)
        } else {
            Err(ParamError::NotAChoice {
                key: key.to_owned(),
                value: value.to_owned(),
                choices: choices.join(", "),
            })
        }
    }
}

fn invalid(key: &str, value: &str, expected: &'static str) -> ParamError {
    ParamError::Invalid {
        key: key.to_owned(),
        value: value.to_owned(),
        expected,
    }
}

impl fmt::Display for Params {
    /// The "key=value" lines `parse` reads.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        for (k, v) in &self.entries {
            writeln!(f, "{k}={v}")?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_lines_comments_and_values_with_equals() {
        let p = Params::parse("# comment\n friction_b = 0.25 \n\nname=a=b\nflag=off\n").unwrap();
        assert_eq!(p.f64("friction_b").unwrap(), 0.25);
        assert_eq!(p.get("name"), Some("a=b"));
        assert!(!p.bool_or("flag", true).unwrap());
        assert_eq!(p.f64_or("absent", 1.5).unwrap(), 1.5);
        assert_eq!(p.keys().collect::<Vec<_>>(), ["friction_b", "name", "flag"]);
        assert_eq!(Params::parse(&p.to_string()).unwrap(), p);
    }

    #[test]
    fn pairs_split_at_the_first_equals_sign() {
        assert_eq!(split_pair("k=v"), Ok(("k", "v")));
        assert_eq!(split_pair("k="), Ok(("k", "")));
        assert_eq!(split_pair(" k = a=b "), Ok(("k", "a=b")));
        for bad in ["", "k", " =v", "=", "  "] {
            assert_eq!(
                split_pair(bad),
                Err(ParamError::NotAPair(bad.into())),
                "{bad:?}"
            );
        }
        assert_eq!(
            split_pair("ts").unwrap_err().to_string(),
            "expected `key=value`, got `ts`"
        );
    }

    #[test]
    fn errors_name_the_key_or_line() {
        let e = Params::parse("a=1\nnonsense\n").unwrap_err();
        assert_eq!(
            e.to_string(),
            "parameter line 2: expected `key=value`, got `nonsense`"
        );
        assert_eq!(
            Params::parse("a=1\na=2").unwrap_err(),
            ParamError::Duplicate("a".into())
        );
        let p = Params::parse("friction_c=abc\ninf=inf\nn=-3\nflag=maybe").unwrap();
        assert_eq!(
            p.f64_or("friction_c", 0.4).unwrap_err().to_string(),
            "parameter `friction_c`: expected a finite number, got `abc`"
        );
        assert!(matches!(p.f64("inf"), Err(ParamError::Invalid { key, .. }) if key == "inf"));
        assert!(matches!(p.u64_or("n", 0), Err(ParamError::Invalid { key, .. }) if key == "n"));
        assert!(
            matches!(p.bool_or("flag", true), Err(ParamError::Invalid { key, .. }) if key == "flag")
        );
        assert_eq!(
            p.choice_or("flag", &["a", "b"], "a")
                .unwrap_err()
                .to_string(),
            "parameter `flag`: expected one of a, b, got `maybe`"
        );
        assert_eq!(
            p.f64("gone").unwrap_err().to_string(),
            "parameter `gone` is required"
        );
        assert_eq!(
            p.check_known(&["friction_c", "inf", "n"])
                .unwrap_err()
                .to_string(),
            "unknown parameter `flag` (known: friction_c, inf, n)"
        );
    }
}
