//! Every name the cluster uses in NATS, derived from one cluster name, and the partition of a
//! vehicle. Vehicle ids may hold `.`, which separates subject tokens: in subjects and keys it
//! is written `=`, which ids never hold.

/// The streams, buckets and subjects of one cluster.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Names {
    /// The cluster's name: `[A-Za-z0-9_-]`, the prefix of everything below.
    pub cluster: String,
}

/// Why a cluster name cannot name streams and buckets.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("a cluster name is 1 to 32 characters of A-Z, a-z, 0-9, '_', '-'; got {0:?}")]
pub struct InvalidClusterName(pub String);

impl Names {
    /// The names of cluster `name`.
    pub fn new(name: &str) -> Result<Self, InvalidClusterName> {
        let ok = !name.is_empty()
            && name.len() <= 32
            && name
                .bytes()
                .all(|b| b.is_ascii_alphanumeric() || b == b'_' || b == b'-');
        if !ok {
            return Err(InvalidClusterName(name.to_string()));
        }
        Ok(Self {
            cluster: name.to_string(),
        })
    }

    /// The stream of every vehicle's samples.
    pub fn samples_stream(&self) -> String {
        format!("{}_samples", self.cluster)
    }

    /// Every subject of the samples stream.
    pub fn samples_subjects(&self) -> String {
        format!("{}.samples.>", self.cluster)
    }

    /// The subject of one vehicle's samples: `<cluster>.samples.<partition>.<id>`.
    pub fn samples_subject(&self, partition: u32, id: &str) -> String {
        format!("{}.samples.{partition}.{}", self.cluster, key(id))
    }

    /// Every vehicle's subject in one partition.
    pub fn partition_subjects(&self, partition: u32) -> String {
        format!("{}.samples.{partition}.>", self.cluster)
    }

    /// The vehicle id of a samples subject.
    pub fn vehicle_of_subject(&self, subject: &str) -> Option<String> {
        let rest = subject
            .strip_prefix(&self.cluster)?
            .strip_prefix(".samples.")?;
        let (_, token) = rest.split_once('.')?;
        Some(id_of_key(token))
    }

    /// The subject on which committed alarm events of a vehicle are published.
    pub fn alarm_subject(&self, id: &str) -> String {
        format!("{}.alarms.{}", self.cluster, key(id))
    }

    /// Every alarm subject.
    pub fn alarm_subjects(&self) -> String {
        format!("{}.alarms.>", self.cluster)
    }

    /// A KV bucket of the cluster: `leases`, `nodes`, `snapshots`, `statuses`, `vehicles`.
    pub fn bucket(&self, what: &str) -> String {
        format!("{}_{what}", self.cluster)
    }
}

/// A vehicle id as a subject token or KV key.
pub fn key(id: &str) -> String {
    id.replace('.', "=")
}

/// The vehicle id of a key.
pub fn id_of_key(key: &str) -> String {
    key.replace('=', ".")
}

/// The lease key of a partition.
pub fn partition_key(partition: u32) -> String {
    format!("p{partition}")
}

/// The partition of a vehicle: FNV-1a of its id, modulo the partition count. Stable across
/// builds and machines (unlike the standard library's hasher), so every node agrees.
pub fn partition_of(id: &str, partitions: u32) -> u32 {
    (fnv1a(id.as_bytes()) % u64::from(partitions.max(1))) as u32
}

/// FNV-1a, 64 bits.
pub fn fnv1a(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf2_9ce4_8422_2325, |h, &b| {
        (h ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3)
    })
}

/// The node that should own `partition` among `nodes`: the highest of a hash of both
/// (rendezvous hashing), so that a node joining or leaving moves only the partitions it takes
/// or held.
pub fn preferred_owner(partition: u32, nodes: &[String]) -> Option<&str> {
    nodes
        .iter()
        .max_by_key(|n| {
            let mut b = n.as_bytes().to_vec();
            b.extend_from_slice(&partition.to_le_bytes());
            // A final mix: FNV-1a of nearby inputs differs mostly in its low bits.
            let h = fnv1a(&b);
            (h ^ (h >> 29)).wrapping_mul(0xbf58_476d_1ce4_e5b9)
        })
        .map(String::as_str)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn subjects_keep_dotted_ids_in_one_token() {
        let n = Names::new("c1").unwrap();
        let s = n.samples_subject(7, "ugv.1");
        assert_eq!(s, "c1.samples.7.ugv=1");
        assert_eq!(n.vehicle_of_subject(&s).as_deref(), Some("ugv.1"));
        assert_eq!(n.vehicle_of_subject("c2.samples.7.x"), None);
        assert!(Names::new("a.b").is_err());
        assert!(Names::new("").is_err());
    }

    #[test]
    fn partitions_are_stable_and_spread() {
        // Known values: a different hash would move every vehicle of a running cluster.
        assert_eq!(fnv1a(b""), 0xcbf2_9ce4_8422_2325);
        assert_eq!(fnv1a(b"a"), 0xaf63_dc4c_8601_ec8c);
        let mut counts = [0u32; 8];
        for i in 0..8000 {
            counts[partition_of(&format!("ugv{i}"), 8) as usize] += 1;
        }
        assert!(
            counts.iter().all(|&c| (800..1200).contains(&c)),
            "{counts:?}"
        );
    }

    #[test]
    fn a_joining_node_takes_partitions_only_from_others() {
        let three: Vec<String> = ["a", "b", "c"].map(String::from).to_vec();
        let four: Vec<String> = ["a", "b", "c", "d"].map(String::from).to_vec();
        let mut moved = 0;
        for p in 0..64 {
            let before = preferred_owner(p, &three).unwrap();
            let after = preferred_owner(p, &four).unwrap();
            if before != after {
                assert_eq!(after, "d", "partition {p} moved between old nodes");
                moved += 1;
            }
        }
        assert!((8..=26).contains(&moved), "{moved} of 64 moved");
    }
}
