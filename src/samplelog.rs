//! Sample logs: CSV with the header `t,x,y,theta,theta_dot,tau1,tau2,tau3,tau4`, or NDJSON with
//! lines `{"t": .., "y": [x, y, theta, theta_dot], "tau": [4]}`, told apart by content.

use crate::dynamics::Sample;
use std::io::{BufRead, Write};

/// The header line of a CSV log.
pub const CSV_HEADER: &str = "t,x,y,theta,theta_dot,tau1,tau2,tau3,tau4";

/// Why a log cannot be read.
#[derive(Debug, thiserror::Error)]
pub enum LogError {
    /// The file or stream failed.
    #[error("cannot read the log: {0}")]
    Io(#[from] std::io::Error),
    /// A line (1-based) that is not a valid sample.
    #[error("line {line}: {problem}")]
    Line {
        /// 1-based.
        line: usize,
        /// What is wrong with it.
        problem: LineProblem,
    },
    /// Not one sample.
    #[error("the log has no samples")]
    Empty,
}

/// What is wrong with one line of a log.
#[derive(Debug, thiserror::Error)]
pub enum LineProblem {
    /// The first line is neither the CSV header nor an NDJSON object.
    #[error("expected the CSV header `{CSV_HEADER}` or an NDJSON object")]
    Header,
    /// A CSV field that does not parse.
    #[error("{column} is not a number: {text:?}")]
    NotANumber {
        /// The column's name in the header.
        column: &'static str,
        /// The field as written.
        text: String,
    },
    /// A CSV row with the wrong number of fields.
    #[error("expected 9 comma-separated values, found {0}")]
    Columns(usize),
    /// An NDJSON line that is not a sample object.
    #[error("invalid sample: {0}")]
    Json(serde_json::Error),
}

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
    /// A reader of CSV or NDJSON, told apart by the first line.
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

    fn error(&self, problem: LineProblem) -> LogError {
        LogError::Line {
            line: self.line,
            problem,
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
                        return Some(Err(self.error(LineProblem::Header)));
                    }
                    self.format = Some(Format::Csv);
                    continue;
                }
                Some(_) => {}
            }
            return Some(match self.format {
                Some(Format::Ndjson) => serde_json::from_str::<Sample>(text)
                    .map_err(|e| self.error(LineProblem::Json(e))),
                _ => parse_csv_row(text).map_err(|p| self.error(p)),
            });
        }
    }
}

fn parse_csv_row(text: &str) -> Result<Sample, LineProblem> {
    let mut v = [0.0; 9];
    let mut n = 0;
    for (f, name) in text
        .split(',')
        .zip(CSV_HEADER.split(',').chain(std::iter::repeat("")))
    {
        if n < 9 {
            let f = f.trim();
            v[n] = f.parse::<f64>().map_err(|_| LineProblem::NotANumber {
                column: name,
                text: f.to_string(),
            })?;
        }
        n += 1;
    }
    if n != 9 {
        return Err(LineProblem::Columns(n));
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
            Err(LogError::Line { line, problem }) => {
                assert_eq!(*line, 4);
                assert!(problem.to_string().contains("theta"), "{problem}");
            }
            other => panic!("{other:?}"),
        }
        let r = read("{\"t\": 0, \"y\": [1, 2, 3], \"tau\": [0, 0, 0, 0]}\n");
        assert!(matches!(r[0], Err(LogError::Line { line: 1, .. })));
        let r = read("time,x\n");
        assert!(matches!(r[0], Err(LogError::Line { line: 1, .. })));
    }
}
