//! A vehicle's id, checked once where it enters: 1 to 64 of `A-Z a-z 0-9 _ . -`, so that it is
//! safe in a path, a NATS subject, a Zenoh key and a file name alike.

use serde::{Deserialize, Serialize};

/// The characters and length of a vehicle id, as a pattern (for OpenAPI).
pub const VEHICLE_ID_PATTERN: &str = "^[A-Za-z0-9_.-]{1,64}$";

/// A vehicle id that has been checked.
#[derive(Clone, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(try_from = "String", into = "String")]
pub struct VehicleId(String);

/// Why a text is not a vehicle id.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("vehicle ids are 1 to 64 characters of A-Z, a-z, 0-9, '_', '.', '-'; got {0:?}")]
pub struct InvalidVehicleId(pub String);

impl VehicleId {
    /// Whether `id` would make a vehicle id.
    pub fn is_valid(id: &str) -> bool {
        (1..=64).contains(&id.len())
            && id
                .bytes()
                .all(|b| b.is_ascii_alphanumeric() || b"_.-".contains(&b))
    }

    /// The id as text.
    pub fn as_str(&self) -> &str {
        &self.0
    }
}

impl TryFrom<String> for VehicleId {
    type Error = InvalidVehicleId;

    fn try_from(id: String) -> Result<Self, Self::Error> {
        if Self::is_valid(&id) {
            Ok(Self(id))
        } else {
            Err(InvalidVehicleId(id))
        }
    }
}

impl std::str::FromStr for VehicleId {
    type Err = InvalidVehicleId;

    fn from_str(id: &str) -> Result<Self, Self::Err> {
        Self::try_from(id.to_string())
    }
}

impl From<VehicleId> for String {
    fn from(id: VehicleId) -> Self {
        id.0
    }
}

impl std::ops::Deref for VehicleId {
    type Target = str;

    fn deref(&self) -> &str {
        &self.0
    }
}

/// As its text: `"ugv1"`, the way an id is quoted in a message.
impl std::fmt::Debug for VehicleId {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        std::fmt::Debug::fmt(&self.0, f)
    }
}

impl std::fmt::Display for VehicleId {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

#[cfg(test)]
mod tests {
    use super::{VEHICLE_ID_PATTERN, VehicleId};

    #[test]
    fn an_id_is_checked_where_it_is_made_and_agrees_with_its_pattern() {
        let long = "a".repeat(64);
        for ok in ["ugv1", "A.b_c-9", long.as_str()] {
            assert_eq!(ok.parse::<VehicleId>().unwrap().as_str(), ok);
        }
        let too_long = "a".repeat(65);
        for bad in ["", "bad id", "ü", "a/b", too_long.as_str()] {
            let e = bad.parse::<VehicleId>().unwrap_err();
            assert!(e.to_string().contains("1 to 64"), "{e}");
        }
        assert!(serde_json::from_str::<VehicleId>("\"x y\"").is_err());
        assert_eq!(VEHICLE_ID_PATTERN, "^[A-Za-z0-9_.-]{1,64}$");
    }
}
