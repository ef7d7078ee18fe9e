//! Sample logs: CSV with the header `t,x,y,theta,theta_dot,tau1,tau2,tau3,tau4`, or NDJSON with
//! lines `{"t": .., "y": [x, y, theta, theta_dot], "tau": [4]}`, told apart by content.
//!
//! A log whose torques are the mean command over the interval each sample closes (a robot
//! that controls faster than it logs) says so: the CSV columns are `tau1_mean..tau4_mean`, the
//! NDJSON key is `tau_mean`. [`Reader::torque`] reports which.

use crate::dynamics::{Sample, TorqueMeaning};
use serde::Deserialize;
use std::io::{BufRead, Write};

/// The header line of a CSV log of point torques.
pub const CSV_HEADER: &str = "t,x,y,theta,theta_dot,tau1,tau2,tau3,tau4";
/// The header line of a CSV log of interval-mean torques.
pub const CSV_HEADER_MEAN: &str = "t,x,y,theta,theta_dot,tau1_mean,tau2_mean,tau3_mean,tau4_mean";

/// The CSV header for torques of this meaning.
pub fn csv_header(torque: TorqueMeaning) -> &'static str {
    match torque {
        TorqueMeaning::Point => CSV_HEADER,
        TorqueMeaning::IntervalMean => CSV_HEADER_MEAN,
    }
}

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
    /// An NDJSON sample with both or neither of `tau` and `tau_mean`.
    #[error(
        "a sample carries exactly one of `tau` (point torques) and `tau_mean` (interval means)"
    )]
    TorqueForm,
    /// An NDJSON log that changes from one torque form to the other.
    #[error("the log's earlier samples carry {0:?} torques; one log keeps one form")]
    MixedTorque(TorqueMeaning),
}

/// One NDJSON line: `tau` or `tau_mean`.
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct Line {
    t: f64,
    y: [f64; 4],
    tau: Option<[f64; 4]>,
    tau_mean: Option<[f64; 4]>,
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
    torque: Option<TorqueMeaning>,
    /// The current line's bytes: a CSV row is parsed from them without a UTF-8 pass over the
    /// whole line.
    buf: Vec<u8>,
}

impl<R: BufRead> Reader<R> {
    /// A reader of CSV or NDJSON, told apart by the first line.
    pub fn new(input: R) -> Self {
        Self {
            input,
            line: 0,
            format: None,
            torque: None,
            buf: Vec::new(),
        }
    }

    /// The 1-based number of the last line read.
    pub fn line(&self) -> usize {
        self.line
    }

    /// What the log's torques are, once its header (CSV) or first sample (NDJSON) is read.
    pub fn torque(&self) -> Option<TorqueMeaning> {
        self.torque
    }
}

/// One NDJSON sample; `torque` is the log's torque form so far, and becomes this line's.
fn parse_ndjson(text: &[u8], torque: &mut Option<TorqueMeaning>) -> Result<Sample, LineProblem> {
    #[cfg(feature = "fast-parse")]
    let fast = crate::wire::fast_json::sample(text);
    #[cfg(not(feature = "fast-parse"))]
    let fast = None;
    let (sample, meaning) = match fast {
        Some(read) => read,
        None => any_ndjson_sample(text)?,
    };
    match *torque {
        Some(known) if known != meaning => return Err(LineProblem::MixedTorque(known)),
        _ => *torque = Some(meaning),
    }
    Ok(sample)
}

/// One NDJSON sample as serde_json reads any JSON, or what is wrong with it.
pub(crate) fn any_ndjson_sample(text: &[u8]) -> Result<(Sample, TorqueMeaning), LineProblem> {
    let l: Line = serde_json::from_slice(text).map_err(LineProblem::Json)?;
    let (tau, meaning) = match (l.tau, l.tau_mean) {
        (Some(t), None) => (t, TorqueMeaning::Point),
        (None, Some(t)) => (t, TorqueMeaning::IntervalMean),
        _ => return Err(LineProblem::TorqueForm),
    };
    Ok((
        Sample {
            t: l.t,
            y: l.y,
            tau,
        },
        meaning,
    ))
}

impl<R: BufRead> Reader<R> {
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
            match self.input.read_until(b'\n', &mut self.buf) {
                Ok(0) => return None,
                Ok(_) => self.line += 1,
                Err(e) => return Some(Err(LogError::Io(e))),
            }
            let text = self.buf.trim_ascii();
            if text.is_empty() {
                continue;
            }
            match self.format {
                None if text.starts_with(b"{") => self.format = Some(Format::Ndjson),
                None => {
                    let header = String::from_utf8_lossy(text);
                    let header: Vec<&str> = header.split(',').map(str::trim).collect();
                    let header = header.join(",");
                    self.torque = [TorqueMeaning::Point, TorqueMeaning::IntervalMean]
                        .into_iter()
                        .find(|m| header == csv_header(*m));
                    if self.torque.is_none() {
                        return Some(Err(self.error(LineProblem::Header)));
                    }
                    self.format = Some(Format::Csv);
                    continue;
                }
                Some(_) => {}
            }
            let row = match self.format {
                Some(Format::Ndjson) => parse_ndjson(text, &mut self.torque),
                _ => parse_csv_row(text, self.torque.unwrap_or_default()),
            };
            return Some(row.map_err(|p| self.error(p)));
        }
    }
}

/// Lines of a CSV log after its header, read but not parsed. A row parses alone, so chunks of
/// them can be parsed on other threads and taken in order: [`Rows::parse`] gives what
/// [`Reader`] would have given for them.
pub struct Rows {
    bytes: Vec<u8>,
    /// Each line's end in `bytes`.
    ends: Vec<usize>,
    /// The 1-based number of the first line; the others follow it.
    first_line: usize,
    torque: TorqueMeaning,
    /// The read error that ended the chunk, after its lines.
    failed: Option<std::io::Error>,
}

impl Rows {
    /// Whether the log cannot be read past these rows.
    pub fn failed(&self) -> bool {
        self.failed.is_some()
    }

    /// Each non-blank row's sample or error, with its line; a read error last.
    pub fn parse(self) -> Vec<(Result<Sample, LogError>, usize)> {
        let mut out = Vec::with_capacity(self.ends.len() + 1);
        let mut start = 0;
        for (&end, line) in self.ends.iter().zip(self.first_line..) {
            let text = self.bytes[start..end].trim_ascii();
            start = end;
            if text.is_empty() {
                continue;
            }
            let row = parse_csv_row(text, self.torque)
                .map_err(|problem| LogError::Line { line, problem });
            out.push((row, line));
        }
        if let Some(e) = self.failed {
            // Where the reader stood: at the last line read.
            out.push((Err(LogError::Io(e)), self.first_line + self.ends.len() - 1));
        }
        out
    }
}

impl<R: BufRead> Reader<R> {
    /// Up to `n` lines of a CSV log whose header is read, unparsed; `None` at the end, and for
    /// a log that is not CSV or whose header is not read yet.
    pub fn rows(&mut self, n: usize) -> Option<Rows> {
        if self.format != Some(Format::Csv) {
            return None;
        }
        let mut rows = Rows {
            bytes: Vec::with_capacity(n * 192),
            ends: Vec::with_capacity(n),
            first_line: self.line + 1,
            torque: self.torque.unwrap_or_default(),
            failed: None,
        };
        while rows.ends.len() < n {
            match self.input.read_until(b'\n', &mut rows.bytes) {
                Ok(0) => break,
                Ok(_) => {
                    self.line += 1;
                    rows.ends.push(rows.bytes.len());
                }
                Err(e) => {
                    rows.failed = Some(e);
                    break;
                }
            }
        }
        (!rows.ends.is_empty() || rows.failed.is_some()).then_some(rows)
    }
}

/// The columns' names, for errors.
fn columns(torque: TorqueMeaning) -> [&'static str; 9] {
    let mut names = [""; 9];
    for (n, c) in names.iter_mut().zip(csv_header(torque).split(',')) {
        *n = c;
    }
    names
}

/// A number as Rust spells one (`1.5`, `-2e-3`, `inf`), correctly rounded.
#[cfg(feature = "fast-parse")]
fn parse_f64(b: &[u8]) -> Option<f64> {
    fast_float2::parse(b).ok()
}

/// A number as Rust spells one (`1.5`, `-2e-3`, `inf`), correctly rounded.
#[cfg(not(feature = "fast-parse"))]
fn parse_f64(b: &[u8]) -> Option<f64> {
    std::str::from_utf8(b).ok()?.parse().ok()
}

/// A well-formed row's nine numbers in one pass, each parsed where it starts and the comma
/// checked where it ends; `None` for anything else, which [`parse_csv_row`] then reads field
/// by field to say what is wrong. Splitting first and parsing each field after scanned every
/// byte twice: a third of `detect`'s time on a CSV log.
#[cfg(feature = "fast-parse")]
fn parse_csv_numbers(text: &[u8]) -> Option<[f64; 9]> {
    let mut v = [0.0; 9];
    let mut rest = text;
    for (i, slot) in v.iter_mut().enumerate() {
        rest = rest.trim_ascii_start();
        let (x, used) = fast_float2::parse_partial::<f64, _>(rest).ok()?;
        *slot = x;
        rest = rest[used..].trim_ascii_start();
        match rest.split_first() {
            Some((b',', tail)) if i < 8 => rest = tail,
            None if i == 8 => return Some(v),
            _ => return None,
        }
    }
    None
}

/// One CSV row, from its bytes: nine comma-separated numbers.
fn parse_csv_row(text: &[u8], torque: TorqueMeaning) -> Result<Sample, LineProblem> {
    #[cfg(feature = "fast-parse")]
    let one_pass = parse_csv_numbers(text);
    #[cfg(not(feature = "fast-parse"))]
    let one_pass = None;
    let v = match one_pass {
        Some(v) => v,
        None => parse_csv_fields(text, torque)?,
    };
    Ok(Sample {
        t: v[0],
        y: [v[1], v[2], v[3], v[4]],
        tau: [v[5], v[6], v[7], v[8]],
    })
}

/// A row's nine numbers field by field, or what is wrong with it.
fn parse_csv_fields(text: &[u8], torque: TorqueMeaning) -> Result<[f64; 9], LineProblem> {
    let mut v = [0.0; 9];
    let mut n = 0;
    for field in text.split(|b| *b == b',') {
        if n < 9 {
            let field = field.trim_ascii();
            v[n] = parse_f64(field).ok_or_else(|| LineProblem::NotANumber {
                column: columns(torque)[n],
                text: String::from_utf8_lossy(field).into_owned(),
            })?;
        }
        n += 1;
    }
    if n != 9 {
        return Err(LineProblem::Columns(n));
    }
    Ok(v)
}

/// Writes samples in the CSV form `detect` reads, with the header of their torques' meaning.
pub fn write_csv<W: Write>(
    mut out: W,
    samples: impl IntoIterator<Item = Sample>,
    torque: TorqueMeaning,
) -> std::io::Result<()> {
    writeln!(out, "{}", csv_header(torque))?;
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

    /// Each item as a comparable line: its line and its sample's bits or its error's text.
    fn shown(item: &Result<Sample, LogError>, line: usize) -> String {
        match item {
            Ok(s) => format!("{line}: {:?}", s.t.to_bits()),
            Err(e) => format!("{line}: {e}"),
        }
    }

    #[test]
    fn rows_parse_as_the_reader_reads_them() {
        let log = "t,x,y,theta,theta_dot,tau1,tau2,tau3,tau4\r\n0,1,2,3,4,5,6,7,8\n\n  \n\
                   0.01,1,2,3,4,5,6,7,8\r\n0.02,1,2,x,4,5,6,7,8\n0.03,1,2,3,4,5,6,7\n\
                   0.04 , 1,2,3,4,5,6,7,8\n0.05,1,2,3,4,5,6,7,8";
        let mut whole = Reader::new(log.as_bytes());
        let mut want = Vec::new();
        while let Some(item) = whole.next() {
            want.push(shown(&item, whole.line()));
        }
        for n in [1, 2, 3, 100] {
            let mut r = Reader::new(log.as_bytes());
            let first = r.next().unwrap();
            let mut got = vec![shown(&first, r.line())];
            while let Some(rows) = r.rows(n) {
                got.extend(rows.parse().iter().map(|(item, line)| shown(item, *line)));
            }
            assert_eq!(got, want, "{n} lines a chunk");
        }
    }

    #[test]
    fn an_ndjson_log_has_no_rows() {
        let mut r = Reader::new(&b"{\"t\":0,\"y\":[0,0,0,0],\"tau\":[0,0,0,0]}\n"[..]);
        assert!(r.next().unwrap().is_ok());
        assert!(r.rows(10).is_none());
    }

    #[cfg(feature = "fast-parse")]
    #[test]
    fn the_one_pass_row_reads_what_the_field_by_field_one_reads() {
        let slow = |text: &str| {
            parse_csv_fields(text.as_bytes(), TorqueMeaning::Point)
                .ok()
                .map(|v| v.map(f64::to_bits))
        };
        let rows = [
            "0,2.0021038021899473,0.010836762266140967,1.5702154354661741,0.49493366467435274,0.1567241379310345,-0.09672413793103452,0.05327586206896552,0.006724137931034463",
            " 1 , -2e-3 ,3.5E+2,\t4,5,6,7,8,9 ",
            "inf,-inf,NaN,1e308,1e-320,-0,+1.5,.5,5.",
            "1,2,3,4,5,6,7,8",
            "1,2,3,4,5,6,7,8,9,10",
            "1,2,3,4,5,6,7,8,",
            "1,2,,4,5,6,7,8,9",
            "1,2,3 4,4,5,6,7,8,9",
            "1,2,3,4,5,6,7,8,9e",
            "1,2,3,4,5,6,7,8,0x10",
            "1;2;3;4;5;6;7;8;9",
        ];
        for row in rows {
            let fast = parse_csv_numbers(row.trim().as_bytes()).map(|v| v.map(f64::to_bits));
            let want = slow(row.trim());
            // The one pass may decline a row the fields read (the slow path then reads it),
            // never read a row differently.
            assert!(
                fast.is_none() || fast == want,
                "{row:?}: {fast:?} against {want:?}"
            );
            if want.is_some() {
                assert_eq!(fast, want, "{row:?}: a well-formed row takes the one pass");
            }
        }
    }

    #[test]
    fn numbers_parse_as_the_standard_library_parses_them() {
        let cases = [
            "0",
            "-0",
            "1.5",
            "2.0021038021899473",
            "0.010836762266140967",
            "-0.09672413793103452",
            "1e-320",
            "4.9e-324",
            "1.7976931348623157e308",
            "1e400",
            "-1e400",
            "+1",
            ".5",
            "5.",
            "1E5",
            "1e+5",
            "inf",
            "-inf",
            "infinity",
            "NaN",
            "nan",
            "",
            "-",
            "1e",
            "0x10",
            "1_0",
            "1.2.3",
            "١",
            " 1",
            "1 ",
        ];
        for c in cases {
            let ours = parse_f64(c.as_bytes()).map(f64::to_bits);
            let std = c.parse::<f64>().ok().map(f64::to_bits);
            // Every NaN reads as a NaN.
            let nan = |b: Option<u64>| b.map(|b| f64::from_bits(b).is_nan());
            if nan(std) == Some(true) {
                assert_eq!(nan(ours), Some(true), "{c:?}");
            } else {
                assert_eq!(ours, std, "{c:?}");
            }
        }
    }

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
        write_csv(&mut csv, [s], TorqueMeaning::Point).unwrap();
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

    #[test]
    fn a_log_says_what_its_torques_are() {
        let mut csv = Vec::new();
        let s = Sample {
            t: 0.1,
            y: [0.0; 4],
            tau: [0.5, 0.0, 0.0, 0.0],
        };
        write_csv(&mut csv, [s], TorqueMeaning::IntervalMean).unwrap();
        let mut r = Reader::new(csv.as_slice());
        assert_eq!(r.next().unwrap().unwrap(), s);
        assert_eq!(r.torque(), Some(TorqueMeaning::IntervalMean));
        let nd = "{\"t\": 0, \"y\": [0, 0, 0, 0], \"tau_mean\": [1, 0, 0, 0]}\n\
                  {\"t\": 1, \"y\": [0, 0, 0, 0], \"tau\": [1, 0, 0, 0]}\n";
        let mut r = Reader::new(nd.as_bytes());
        assert!(r.next().unwrap().is_ok());
        assert_eq!(r.torque(), Some(TorqueMeaning::IntervalMean));
        assert!(matches!(
            r.next(),
            Some(Err(LogError::Line {
                line: 2,
                problem: LineProblem::MixedTorque(TorqueMeaning::IntervalMean)
            }))
        ));
        let both =
            "{\"t\": 0, \"y\": [0, 0, 0, 0], \"tau\": [0, 0, 0, 0], \"tau_mean\": [0, 0, 0, 0]}\n";
        assert!(matches!(
            read(both)[0],
            Err(LogError::Line {
                problem: LineProblem::TorqueForm,
                ..
            })
        ));
    }
}
