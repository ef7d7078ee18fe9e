//! JSON samples in the spelling every writer of them uses, `{"t":…,"y":[…],"tau":[…]}` (or
//! `"tau_mean"` in a log), read in one pass with fast-float2's numbers. serde_json reads a
//! sample as a document of any shape, its numbers correctly rounded by a slower algorithm: it
//! was 6,000 instructions a sample of a JSON frame, five times the detector's cost. Anything
//! but this spelling is left to serde_json, which also says what is wrong.

use crate::dynamics::{Sample, TorqueMeaning};

/// The sample and its torques' meaning, when `text` is exactly one sample object: the keys
/// `t`, `y` and `tau` or `tau_mean` in that order, JSON numbers, and JSON whitespace between
/// the tokens; `None` for any other text, valid or not. A sample read here is the one
/// serde_json reads (both round correctly).
pub fn sample(text: &[u8]) -> Option<(Sample, TorqueMeaning)> {
    let mut c = Cursor(text);
    let read = c.object()?;
    c.end()?;
    Some(read)
}

/// A frame's samples, when `text` is exactly a non-empty JSON array of sample objects with
/// point torques (`tau`), spelt as [`sample`] reads them; `None` otherwise.
pub fn batch(text: &[u8]) -> Option<Vec<Sample>> {
    let mut c = Cursor(text);
    c.token(b"[")?;
    // Sized once: only a sample's braces are in such a frame. Counted in bytes, 255 at a time,
    // so that the count is 16 bytes a step (as a usize, it was 6 instructions a byte).
    let objects = text
        .chunks(255)
        .map(|c| usize::from(c.iter().fold(0u8, |n, b| n + u8::from(*b == b'{'))))
        .sum();
    let mut samples = Vec::with_capacity(objects);
    loop {
        match c.object()? {
            (s, TorqueMeaning::Point) => samples.push(s),
            (_, TorqueMeaning::IntervalMean) => return None,
        }
        if c.token(b",").is_none() {
            break;
        }
    }
    c.token(b"]")?;
    c.end()?;
    Some(samples)
}

struct Cursor<'a>(&'a [u8]);

impl Cursor<'_> {
    /// JSON's whitespace: space, tab, line feed, carriage return (not form feed).
    fn skip_whitespace(&mut self) {
        while let [b' ' | b'\t' | b'\n' | b'\r', rest @ ..] = self.0 {
            self.0 = rest;
        }
    }

    /// Takes `expected` after any whitespace; otherwise the cursor moves past the whitespace
    /// only, so that another token can be tried there.
    fn token(&mut self, expected: &[u8]) -> Option<()> {
        self.skip_whitespace();
        self.0 = self.0.strip_prefix(expected)?;
        Some(())
    }

    /// `{"t": …, "y": […], "tau" or "tau_mean": […]}`.
    fn object(&mut self) -> Option<(Sample, TorqueMeaning)> {
        self.token(b"{")?;
        self.token(b"\"t\"")?;
        self.token(b":")?;
        let t = self.number()?;
        self.token(b",")?;
        self.token(b"\"y\"")?;
        self.token(b":")?;
        let y = self.four()?;
        self.token(b",")?;
        let meaning = if self.token(b"\"tau\"").is_some() {
            TorqueMeaning::Point
        } else {
            self.token(b"\"tau_mean\"")?;
            TorqueMeaning::IntervalMean
        };
        self.token(b":")?;
        let tau = self.four()?;
        self.token(b"}")?;
        Some((Sample { t, y, tau }, meaning))
    }

    /// Nothing but whitespace left.
    fn end(&mut self) -> Option<()> {
        self.skip_whitespace();
        self.0.is_empty().then_some(())
    }

    /// A JSON number that an f64 holds (serde_json refuses one out of range).
    fn number(&mut self) -> Option<f64> {
        self.skip_whitespace();
        let (x, len) = fast_float2::parse_partial::<f64, _>(self.0).ok()?;
        let spelt = &self.0[..len];
        self.0 = &self.0[len..];
        (is_json_number(spelt) && x.is_finite()).then_some(x)
    }

    /// `[a, b, c, d]`.
    fn four(&mut self) -> Option<[f64; 4]> {
        self.token(b"[")?;
        let mut v = [0.0; 4];
        for (i, x) in v.iter_mut().enumerate() {
            if i > 0 {
                self.token(b",")?;
            }
            *x = self.number()?;
        }
        self.token(b"]")?;
        Some(v)
    }
}

/// Whether a number fast-float read is spelt as JSON spells one (RFC 8259): fast-float also
/// reads `+1`, `.5`, `5.`, `01`, `inf` and `nan`. What it reads of an exponent is JSON's
/// already (digits after `e`, `E`, and a sign).
fn is_json_number(spelt: &[u8]) -> bool {
    let unsigned = spelt.strip_prefix(b"-").unwrap_or(spelt);
    match unsigned {
        [b'0', b'0'..=b'9', ..] => false,
        [b'0'..=b'9', ..] => match unsigned.iter().position(|b| *b == b'.') {
            Some(dot) => unsigned.get(dot + 1).is_some_and(u8::is_ascii_digit),
            None => true,
        },
        _ => false,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::Rng;

    fn by_serde(text: &str) -> Option<(Sample, TorqueMeaning)> {
        crate::samplelog::any_ndjson_sample(text.as_bytes()).ok()
    }

    /// Every number of the samples, as bits.
    fn bits(samples: &[Sample]) -> Vec<u64> {
        samples
            .iter()
            .flat_map(|s| [s.t].into_iter().chain(s.y).chain(s.tau))
            .map(f64::to_bits)
            .collect()
    }

    #[test]
    fn what_the_writers_write_reads_as_serde_json_reads_it() {
        let mut rng = Rng::new(7);
        for i in 0..20_000 {
            // Numbers as they come out of a simulation, and at the edges of an f64.
            let mut x = || match rng.next_u64() % 8 {
                0 => f64::from_bits(rng.next_u64() >> 2),
                1 => (rng.normal() * 1e3).round(),
                2 => -0.0,
                3 => f64::MIN_POSITIVE * rng.uniform(),
                _ => rng.normal() * 10f64.powi((rng.next_u64() % 40) as i32 - 20),
            };
            let s = Sample {
                t: x().abs(),
                y: [x(), x(), x(), x()],
                tau: [x(), x(), x(), x()],
            };
            let line = if i % 2 == 0 {
                serde_json::to_string(&s).unwrap()
            } else {
                format!(
                    "{{ \"t\" : {:e},\t\"y\":[{}, {},{:E} ,{}],\r\n\"tau_mean\":[{},{},{},{}] }} ",
                    s.t, s.y[0], s.y[1], s.y[2], s.y[3], s.tau[0], s.tau[1], s.tau[2], s.tau[3]
                )
            };
            let ours = sample(line.as_bytes()).unwrap_or_else(|| panic!("{line}"));
            let serde = by_serde(&line).unwrap();
            assert_eq!(ours.1, serde.1, "{line}");
            assert_eq!(bits(&[ours.0]), bits(&[serde.0]), "{line}");
        }
    }

    #[test]
    fn any_other_text_is_left_to_serde_json() {
        let ok = r#"{"t":1,"y":[1,2,3,4],"tau":[5,6,7,8]}"#;
        assert!(sample(ok.as_bytes()).is_some());
        for (from, to) in [
            ("1,", "1e400,"),
            ("1,", "+1,"),
            ("1,", ".5,"),
            ("1,", "5.,"),
            ("1,", "01,"),
            ("1,", "1e,"),
            ("1,", "1e+,"),
            ("1,", "-.5,"),
            ("1,", "0.e1,"),
            ("1,", "5.e3,"),
            ("1,", "-01,"),
            ("1,", "-inf,"),
            ("1,", "nan,"),
            ("1,", "- 1,"),
            ("1,", "NaN,"),
            ("1,", "Infinity,"),
            ("1,", "\"1\","),
            ("\"t\"", "\"\\u0074\""),
            (":[5", ": [5,"),
            ("8]}", "8],}"),
            ("8]}", "8]}}"),
            ("8]}", "8],\"x\":1}"),
            ("4],", "4,5],"),
            ("[1,", "\u{c}[1,"),
            ("{", "[{"),
        ] {
            let bad = ok.replacen(from, to, 1);
            assert_ne!(bad, ok);
            assert!(sample(bad.as_bytes()).is_none(), "{bad}");
        }
        // Keys in another order are JSON all the same: serde_json reads them.
        let reordered = r#"{"y":[1,2,3,4],"t":1,"tau":[5,6,7,8]}"#;
        assert!(sample(reordered.as_bytes()).is_none());
        assert!(by_serde(reordered).is_some());
    }

    #[test]
    fn a_frame_as_clients_spell_it_reads_as_serde_json_reads_it() {
        let mut rng = Rng::new(11);
        for n in 1..40 {
            let frame: Vec<Sample> = (0..n)
                .map(|k| Sample {
                    t: k as f64 * 0.01 + rng.uniform(),
                    y: std::array::from_fn(|_| rng.normal() * 10.0),
                    tau: std::array::from_fn(|_| rng.normal()),
                })
                .collect();
            let text = serde_json::to_string(&frame).unwrap();
            let spaced = text.replace(',', " ,\n ").replace('[', "[ ");
            let serde: Vec<Sample> = serde_json::from_str(&text).unwrap();
            for t in [&text, &spaced] {
                let ours = batch(t.as_bytes()).unwrap_or_else(|| panic!("{t}"));
                assert_eq!(bits(&ours), bits(&serde));
                assert_eq!(ours.capacity(), n, "sized once");
            }
        }
    }

    #[test]
    fn any_other_frame_is_left_to_serde_json() {
        let one = r#"{"t":1,"y":[1,2,3,4],"tau":[5,6,7,8]}"#;
        assert_eq!(
            batch(format!("[{one},{one}]").as_bytes()).map(|v| v.len()),
            Some(2)
        );
        let mean = one.replace("tau", "tau_mean");
        for bad in [
            "[]".to_string(),
            format!("[{one},]"),
            format!("[{one}"),
            format!("[{one}]]"),
            format!("[{one},{mean}]"),
            format!("[{one},[{one}]]"),
            format!("[{one},1]"),
            one.to_string(),
        ] {
            assert!(batch(bad.as_bytes()).is_none(), "{bad}");
        }
    }
}
