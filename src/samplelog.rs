//! Sample logs: CSV with the header `t,x,y,theta,theta_dot,tau1,tau2,tau3,tau4`, or NDJSON with
//! lines `{"t": .., "y": [x, y, theta, theta_dot], "tau": [4]}`, told apart by content.

use crate::detector::Sample;
use std::io::{BufRead, Write};

pub const CSV_HEADER: &str = "t,x,y,theta,theta_dot,tau1,tau2,tau3,tau4";

#[derive(Debug)]
pub enum LogError {
    Io(std::io::Error),
    /// A line (1-based) that is not a valid sample.
    Line {
        line: usize,
        message: String,
    },
    Empty,
}

impl std::fmt::Display for LogError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            LogError::Io(e) => write!(f, "cannot read the log: {e}"),
            LogError::Line { line, message } => write!(f, "line {line}: {message}"),
            LogError::Empty => f.write_str("the log has no samples"),
        }
    }
}

impl std::error::Error for LogError {}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Format {
    Csv,
    Ndjson,
}

/// Reads samples one by one; the first error ends the iteration's usefulness (it names the line).
pub struct Reader<R> {
    input: R,
    line: usize,
    format: Option<Format>,
    buf: String,
}

impl<R: BufRead> Reader<R> {
    pub fn new(input: R) -> Self {
        Self {
            input,
            line: 0,
            format: None,
            buf: String::new(),
        }
    }

    /// The 1-based number of the last line read.
    pub fn line(&self) -> usize {
        self.line
    }

    fn error(&self, message: impl Into<String>) -> LogError {
        LogError::Line {
            line: self.line,
            message: message.into(),
        }
    }
}

impl<R: BufRead> Iterator for Reader<R> {
    type Item = Result<Sample, LogError>;

    fn next(&mut self) -> Option<Self::Item> {
        loop {
            self.buf.clear();
            match self.input.read_line(&mut self.buf) {
                Ok(0) => return None,
                Ok(_) => self.line += 1,
                Err(e) => return Some(Err(LogError::Io(e))),
            }
            let text = self.buf.trim();
            if text.is_empty() {
                continue;
            }
            match self.format {
                None if text.starts_with('{') => self.format = Some(Format::Ndjson),
                None => {
                    let header: Vec<&str> = text.split(',').map(str::trim).collect();
                    if header.join(",") != CSV_HEADER {
                        return Some(Err(self.error(format!(
                            "expected the CSV header `{CSV_HEADER}` or an NDJSON object"
                        ))));
                    }
                    self.format = Some(Format::Csv);
                    continue;
                }
                Some(_) => {}
            }
            return Some(match self.format {
                Some(Format::Ndjson) => serde_json::from_str::<Sample>(text)
                    .map_err(|e| self.error(format!("invalid sample: {e}"))),
                _ => parse_csv_row(text).map_err(|m| self.error(m)),
            });
        }
    }
}

fn parse_csv_row(text: &str) -> Result<Sample, String> {
    let mut v = [0.0; 9];
    let mut n = 0;
    for (f, name) in text
        .split(',')
        .zip(CSV_HEADER.split(',').chain(std::iter::repeat("")))
    {
        if n < 9 {
            let f = f.trim();
            v[n] = f
                .parse::<f64>()
                .map_err(|_| format!("{name} is not a number: {f:?}"))?;
        }
        n += 1;
    }
    if n != 9 {
        return Err(format!("expected 9 comma-separated values, found {n}"));
    }
    Ok(Sample {
        t: v[0],
        y: [v[1], v[2], v[3], v[4]],
        tau: [v[5], v[6], v[7], v[8]],
    })
}

/// Writes samples in the CSV form `detect` reads.
pub fn write_csv<W: Write>(
    mut out: W,
    samples: impl IntoIterator<Item = Sample>,
) -> std::io::Result<()> {
    writeln!(out, "{CSV_HEADER}")?;
    for s in samples {
        writeln!(
            out,
            "{},{},{},{},{},{},{},{},{}",
            s.t, s.y[0], s.y[1], s.y[2], s.y[3], s.tau[0], s.tau[1], s.tau[2], s.tau[3]
        )?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn read(text: &str) -> Vec<Result<Sample, LogError>> {
        Reader::new(text.as_bytes()).collect()
    }

    #[test]
    fn csv_and_ndjson_agree() {
        let s = Sample {
            t: 0.5,
            y: [1.0, 2.0, 0.25, -0.5],
            tau: [0.1, 0.2, 0.3, 0.4],
        };
        let mut csv = Vec::new();
        write_csv(&mut csv, [s]).unwrap();
        let a = read(std::str::from_utf8(&csv).unwrap());
        let nd = format!("{}\n", serde_json::to_string(&s).unwrap());
        let b = read(&nd);
        assert_eq!(a.len(), 1);
        assert_eq!(a[0].as_ref().unwrap(), &s);
        assert_eq!(b[0].as_ref().unwrap(), &s);
    }

    #[test]
    fn errors_name_the_line() {
        let text = format!("{CSV_HEADER}\n0,0,0,0,0,0,0,0,0\n\n0.1,0,0,oops,0,0,0,0,0\n");
        let r = read(&text);
        match &r[1] {
            Err(LogError::Line { line, message }) => {
                assert_eq!(*line, 4);
                assert!(message.contains("theta"), "{message}");
            }
            other => panic!("{other:?}"),
        }
        let r = read("{\"t\": 0, \"y\": [1, 2, 3], \"tau\": [0, 0, 0, 0]}\n");
        assert!(matches!(r[0], Err(LogError::Line { line: 1, .. })));
        let r = read("time,x\n");
        assert!(matches!(r[0], Err(LogError::Line { line: 1, .. })));
    }
}
