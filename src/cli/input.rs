//! Where a command's samples come from: a CSV or NDJSON log, read line by line, or a ROS 2
//! bag in MCAP, read whole ([`crate::ros2::bag`]). Told apart by content, not by name.

use super::CliError;
use crate::dynamics::{Sample, TorqueMeaning};
use crate::ros2::bag::{self as rosbag, Topics};
use crate::samplelog::{LogError, Reader, Rows};
use clap::Args;
use std::io::{BufRead, BufReader, Read};
use std::path::Path;

/// How a ROS 2 bag is read.
#[derive(Args, Debug, Clone)]
pub struct BagArgs {
    /// ROS 2 bags: the nav_msgs/msg/Odometry topic (x, y, yaw from the orientation, yaw rate).
    #[arg(long, default_value = "/odom")]
    pub odom_topic: String,
    /// ROS 2 bags: the sensor_msgs/msg/JointState topic whose `effort` is the commanded torques.
    #[arg(long, default_value = "/joint_states")]
    pub joint_topic: String,
    /// ROS 2 bags: the joint names of actuators 1-4, comma-separated; entries are mapped by
    /// name, whatever order the driver publishes them in.
    #[arg(
        long,
        value_delimiter = ',',
        value_name = "J1,J2,J3,J4",
        default_value = "front_left_wheel_joint,front_right_wheel_joint,rear_left_wheel_joint,rear_right_wheel_joint"
    )]
    pub joints: Vec<String>,
}

impl BagArgs {
    pub(super) fn topics(&self) -> Result<Topics, CliError> {
        let joints: [String; 4] = self.joints.clone().try_into().map_err(|j: Vec<String>| {
            CliError::Usage(format!("--joints names 4 joints, got {}", j.len()))
        })?;
        Ok(Topics {
            odom: self.odom_topic.clone(),
            joint: self.joint_topic.clone(),
            joints,
        })
    }
}

/// The first bytes of every MCAP file.
const MCAP_MAGIC: &[u8] = b"\x89MCAP0\r\n";

/// A log's samples, one by one.
pub enum Input {
    /// CSV or NDJSON.
    Text(Reader<Box<dyn BufRead + Send>>),
    /// A bag, read whole; `next` is the 0-based index of the next sample.
    Bag { samples: Vec<Sample>, next: usize },
}

impl Input {
    /// Opens `path` (`-`: standard input), as a bag when it starts with MCAP's magic.
    pub fn open(path: &Path, bag: &BagArgs) -> Result<Self, CliError> {
        let read_error = |source| CliError::Read {
            path: path.to_path_buf(),
            source,
        };
        // Reads of 256 KiB: a 33 MB log in 130 system calls instead of 4,000.
        const CHUNK: usize = 256 << 10;
        let mut input: Box<dyn BufRead + Send> = if path.as_os_str() == "-" {
            Box::new(BufReader::with_capacity(CHUNK, std::io::stdin()))
        } else {
            Box::new(BufReader::with_capacity(
                CHUNK,
                std::fs::File::open(path).map_err(read_error)?,
            ))
        };
        if !input
            .fill_buf()
            .map_err(read_error)?
            .starts_with(MCAP_MAGIC)
        {
            return Ok(Input::Text(Reader::new(input)));
        }
        let mut bytes = Vec::new();
        input.read_to_end(&mut bytes).map_err(read_error)?;
        let name = path.display().to_string();
        let b = rosbag::read(&bytes, &bag.topics()?).map_err(|source| CliError::Bag {
            path: name.clone(),
            source,
        })?;
        if b.unpaired > 0 {
            eprintln!(
                "note: {name}: {} Odometry message(s) had no JointState of the same stamp or within half a sample period before it, and were left out",
                b.unpaired
            );
        }
        Ok(Input::Bag {
            samples: b.samples,
            next: 0,
        })
    }

    /// What the log's torques are, once known: a bag's efforts are the commands at their
    /// stamps.
    pub fn torque(&self) -> Option<TorqueMeaning> {
        match self {
            Input::Text(r) => r.torque(),
            Input::Bag { .. } => Some(TorqueMeaning::Point),
        }
    }

    /// Where the last sample came from.
    pub fn at(&self) -> At {
        match self {
            Input::Text(r) => At::Line(r.line()),
            Input::Bag { next, .. } => At::Sample(*next),
        }
    }
}

/// Where a sample came from, for messages: `line 12`, or `sample 12` of a bag.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum At {
    /// The 1-based line of a text log.
    Line(usize),
    /// The 1-based index of a bag's sample.
    Sample(usize),
}

impl std::fmt::Display for At {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            At::Line(n) => write!(f, "line {n}"),
            At::Sample(n) => write!(f, "sample {n}"),
        }
    }
}

/// Samples read ahead at a time, and how many such chunks wait at most (in each channel).
const CHUNK_SAMPLES: usize = 1024;
const CHUNKS_AHEAD: usize = 4;

/// Reads `input` on scoped threads, a few chunks of samples ahead of `each`, which takes every
/// sample with where it came from, in order; an error from `each` ends the reading, and so
/// does the first sample that does not parse (after `each` has it). Parsing a text log costs
/// more than detecting on it: on two cores the two overlap, and a CSV log's rows, which parse
/// alone, are parsed on two threads ([`read_csv_ahead`]).
pub fn read_ahead<E>(
    input: Input,
    each: impl FnMut(Result<Sample, LogError>, At) -> Result<(), E>,
) -> Result<(), E> {
    match input {
        Input::Text(mut r) => match r.rows(CHUNK_SAMPLES) {
            Some(first) => read_csv_ahead(r, first, each),
            None => read_items_ahead(Input::Text(r), each),
        },
        bag => read_items_ahead(bag, each),
    }
}

/// [`read_ahead`] for any input: one thread reads and parses, in chunks.
fn read_items_ahead<E>(
    input: Input,
    mut each: impl FnMut(Result<Sample, LogError>, At) -> Result<(), E>,
) -> Result<(), E> {
    std::thread::scope(|scope| {
        let (tx, rx) = std::sync::mpsc::sync_channel(CHUNKS_AHEAD);
        scope.spawn(move || {
            let mut input = input;
            loop {
                let mut chunk = Vec::with_capacity(CHUNK_SAMPLES);
                let mut end = false;
                while chunk.len() < CHUNK_SAMPLES {
                    let Some(item) = input.next() else {
                        end = true;
                        break;
                    };
                    end = item.is_err();
                    chunk.push((item, input.at()));
                    if end {
                        break;
                    }
                }
                // A closed channel: the consumer stopped, on an error of its own.
                if tx.send(chunk).is_err() || end {
                    return;
                }
            }
        });
        for chunk in rx {
            for (item, at) in chunk {
                each(item, at)?;
            }
        }
        Ok(())
    })
}

/// [`read_ahead`] for a CSV log past its header: one thread splits it into chunks of rows
/// ([`Rows`]), two parse alternate chunks, and `each` takes them back in turn, so in order.
/// The 200,000-sample log of the benchmarks: 118-119 → 98-105 ms for `detect` on two cores
/// (with two chunks a channel instead of four: 104-110 ms).
fn read_csv_ahead<E>(
    mut reader: Reader<Box<dyn BufRead + Send>>,
    first: Rows,
    mut each: impl FnMut(Result<Sample, LogError>, At) -> Result<(), E>,
) -> Result<(), E> {
    use std::sync::mpsc::sync_channel;
    std::thread::scope(|scope| {
        let [(rows_to_0, rows_of_0), (rows_to_1, rows_of_1)] =
            [(); 2].map(|()| sync_channel::<Rows>(CHUNKS_AHEAD));
        let [(parsed_by_0, from_0), (parsed_by_1, from_1)] =
            [(); 2].map(|()| sync_channel(CHUNKS_AHEAD));
        scope.spawn(move || {
            let rows_to = [rows_to_0, rows_to_1];
            let chunks =
                std::iter::once(first).chain(std::iter::from_fn(|| reader.rows(CHUNK_SAMPLES)));
            for (k, rows) in chunks.enumerate() {
                let failed = rows.failed();
                // A closed channel: the consumer stopped, on an error of its own.
                if rows_to[k % 2].send(rows).is_err() || failed {
                    return;
                }
            }
        });
        for (rows, parsed) in [(rows_of_0, parsed_by_0), (rows_of_1, parsed_by_1)] {
            scope.spawn(move || {
                for chunk in rows {
                    if parsed.send(chunk.parse()).is_err() {
                        return;
                    }
                }
            });
        }
        let from = [from_0, from_1];
        for k in 0.. {
            let Ok(chunk) = from[k % 2].recv() else { break };
            for (item, line) in chunk {
                let failed = item.is_err();
                each(item, At::Line(line))?;
                if failed {
                    return Ok(());
                }
            }
        }
        Ok(())
    })
}

impl Iterator for Input {
    type Item = Result<Sample, LogError>;

    fn next(&mut self) -> Option<Self::Item> {
        match self {
            Input::Text(r) => r.next(),
            Input::Bag { samples, next } => {
                let s = samples.get(*next).copied()?;
                *next += 1;
                Some(Ok(s))
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn csv(rows: usize, bad: usize) -> Vec<u8> {
        let mut log = String::from("t,x,y,theta,theta_dot,tau1,tau2,tau3,tau4\n");
        for i in 0..rows {
            if i == bad {
                log.push_str("oops\n");
            } else if i % 7 == 3 {
                log.push('\n');
            } else {
                log.push_str(&format!(
                    "{},0.5,-1,2,0,0.1,0.2,0.3,0.4\n",
                    i as f64 / 100.0
                ));
            }
        }
        log.into_bytes()
    }

    fn text(bytes: Vec<u8>) -> Input {
        Input::Text(Reader::new(Box::new(std::io::Cursor::new(bytes))))
    }

    /// What a single reader gives, up to and including its first error.
    fn one_by_one(bytes: Vec<u8>) -> Vec<String> {
        let mut input = text(bytes);
        let mut out = Vec::new();
        while let Some(item) = input.next() {
            let end = item.is_err();
            out.push(format!("{} {:?}", input.at(), item.map(|s| s.t.to_bits())));
            if end {
                break;
            }
        }
        out
    }

    fn read_all(bytes: Vec<u8>) -> Vec<String> {
        let mut input = text(bytes);
        let first = input.next().unwrap();
        let mut out = vec![format!("{} {:?}", input.at(), first.map(|s| s.t.to_bits()))];
        read_ahead(input, |item, at| {
            out.push(format!("{at} {:?}", item.map(|s| s.t.to_bits())));
            Ok::<_, ()>(())
        })
        .unwrap();
        out
    }

    #[test]
    fn a_csv_log_parsed_on_two_threads_comes_in_order_and_ends_at_its_first_error() {
        for (rows, bad) in [
            (10_000, usize::MAX),
            (10_000, 5_555),
            (10, 4),
            (3 * 1024, 2048),
        ] {
            let log = csv(rows, bad);
            assert_eq!(
                read_all(log.clone()),
                one_by_one(log),
                "{rows} rows, bad at {bad}"
            );
        }
    }

    #[test]
    fn a_consumer_that_stops_stops_every_thread() {
        let mut taken = 0;
        let stopped = read_ahead(text(csv(50_000, usize::MAX)), |_, _| {
            taken += 1;
            if taken == 3_000 {
                Err("enough")
            } else {
                Ok(())
            }
        });
        assert_eq!((stopped, taken), (Err("enough"), 3_000));
    }
}
