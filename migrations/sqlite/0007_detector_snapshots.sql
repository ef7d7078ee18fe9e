-- Each vehicle's detector as bytes (`Detector::snapshot`), saved every few seconds and at
-- shutdown by a single node, so that a restarted server goes on watching where it left off.
-- `digest` is the SHA-256 of the registration the detector was built for: a snapshot of
-- another registration is never restored. Times are milliseconds since the Unix epoch.
CREATE TABLE detector_snapshots (
    vehicle     TEXT PRIMARY KEY REFERENCES vehicles (id) ON DELETE CASCADE,
    digest      TEXT NOT NULL,
    saved_at_ms INTEGER NOT NULL,
    samples_processed INTEGER NOT NULL,
    samples_rejected  INTEGER NOT NULL,
    state       BLOB NOT NULL
);
