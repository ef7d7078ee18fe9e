//! The admissible range of every configurable number, in one table per type ([`Ranged`]).
//! Validation reads the table, and so does the server's OpenAPI description, so the two
//! cannot disagree. The ranges are physical ("0.1 to 10,000 kg"), and tight enough that any
//! combination of values within them builds a detector whose residuals and thresholds stay
//! finite.

/// A parameter outside the range in which the model means anything.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{name} must be {expected}, got {value}")]
pub struct InvalidParameter {
    /// The parameter's name as it is spelled in configuration files and requests
    /// (`holds.raise_hold`, `poles.position[0]`).
    pub name: String,
    /// The value given.
    pub value: f64,
    /// What it must be, e.g. "0.1 to 10,000 kg".
    pub expected: &'static str,
}

impl InvalidParameter {
    /// The same error, named from the object that holds the parameter: `holds.grace` in the
    /// detector's configuration is `detector.holds.grace` in a vehicle's.
    pub fn under(mut self, prefix: &str) -> Self {
        self.name = format!("{prefix}.{}", self.name);
        self
    }

    /// The same error under another name.
    pub fn renamed(mut self, name: &str) -> Self {
        self.name = name.to_string();
        self
    }

    /// `Ok` when `ok`, else this error: for rules that join several parameters.
    pub fn check(
        name: impl Into<String>,
        value: f64,
        ok: bool,
        expected: &'static str,
    ) -> Result<(), Self> {
        if ok {
            Ok(())
        } else {
            Err(Self {
                name: name.into(),
                value,
                expected,
            })
        }
    }
}

/// The values a parameter may take: `lo` to `hi`, both included unless `lo_open`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Range {
    /// The least value (or the bound above which values lie, when `lo_open`).
    pub lo: f64,
    /// The greatest value.
    pub hi: f64,
    /// `lo` itself is excluded.
    pub lo_open: bool,
    /// The range in words, with its unit: "0.1 to 10,000 kg".
    pub expected: &'static str,
}

impl Range {
    /// `[lo, hi]`.
    pub const fn closed(lo: f64, hi: f64, expected: &'static str) -> Self {
        Self {
            lo,
            hi,
            lo_open: false,
            expected,
        }
    }

    /// `(lo, hi]`.
    pub const fn above(lo: f64, hi: f64, expected: &'static str) -> Self {
        Self {
            lo,
            hi,
            lo_open: true,
            expected,
        }
    }

    /// Whether `v` is in the range (never for a NaN).
    pub fn contains(&self, v: f64) -> bool {
        let above_lo = if self.lo_open {
            v > self.lo
        } else {
            v >= self.lo
        };
        above_lo && v <= self.hi
    }
}

/// One configurable number of a `T`.
#[derive(Debug)]
pub struct Parameter<T> {
    /// Its name relative to `T`, as a request spells it: `raise_hold`, or `position[0]` for
    /// an element of an array.
    pub name: &'static str,
    /// Its value, or `None` when the field is optional and absent.
    pub value: fn(&T) -> Option<f64>,
    /// What it may be.
    pub range: Range,
}

/// A type whose numbers each have a range.
pub trait Ranged: Sized + 'static {
    /// Every configurable number of the type, each once.
    const PARAMETERS: &'static [Parameter<Self>];

    /// Checks every parameter against its range; `prefix` names where `self` sits in the
    /// request (`holds`, or "" at the top), for the error.
    fn check_ranges(&self, prefix: &str) -> Result<(), InvalidParameter> {
        for p in Self::PARAMETERS {
            if let Some(v) = (p.value)(self) {
                let name = if prefix.is_empty() {
                    p.name.to_string()
                } else {
                    format!("{prefix}.{}", p.name)
                };
                InvalidParameter::check(name, v, p.range.contains(v), p.range.expected)?;
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ranges_include_their_ends_unless_open() {
        let r = Range::closed(0.0, 1.0, "0 to 1");
        assert!(r.contains(0.0) && r.contains(1.0) && r.contains(0.5));
        assert!(!r.contains(-1e-300) && !r.contains(1.0 + 1e-15) && !r.contains(f64::NAN));
        let r = Range::above(1.0, 2.0, "more than 1, to 2");
        assert!(!r.contains(1.0) && r.contains(1.0 + 1e-15) && r.contains(2.0));
        assert!(!r.contains(f64::INFINITY));
    }
}
