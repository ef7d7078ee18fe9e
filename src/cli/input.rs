//! Where a command's samples come from: a CSV or NDJSON log, read line by line, or a ROS 2
//! bag in MCAP, read whole ([`crate::rosbag`]). Told apart by content, not by name.

use super::CliError;
use crate::dynamics::{Sample, TorqueMeaning};
use crate::rosbag::{self, Topics};
use crate::samplelog::{LogError, Reader};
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
    fn topics(&self) -> Result<Topics, CliError> {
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

/// Samples read ahead at a time, and how many such chunks wait at most.
const CHUNK_SAMPLES: usize = 1024;
const CHUNKS_AHEAD: usize = 4;

/// Reads `input` on a scoped thread, a few chunks of samples ahead of `each`, which takes every
/// sample with where it came from, in order; an error from `each` ends the reading, and so
/// does the first sample that does not parse (after `each` has it). Parsing a text log costs
/// more than detecting on it: on two cores the two overlap.
pub fn read_ahead<E>(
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
