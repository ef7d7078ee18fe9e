-- Vehicles: configuration and the hash of the device token (never the token itself).
CREATE TABLE vehicles (
    id          TEXT PRIMARY KEY NOT NULL,
    config      TEXT NOT NULL,
    token_hash  TEXT NOT NULL,
    created_at  TEXT NOT NULL,
    updated_at  TEXT NOT NULL
);

-- Alarms, one row per occurrence; a repeat of an active alarm updates its row.
CREATE TABLE alarms (
    id          INTEGER PRIMARY KEY AUTOINCREMENT,
    seq         INTEGER NOT NULL,
    vehicle     TEXT NOT NULL,
    kind        TEXT NOT NULL,
    actuator    INTEGER,
    status      TEXT NOT NULL,
    active      INTEGER NOT NULL,
    raised_t    REAL,
    raised_at   TEXT NOT NULL,
    cleared_t   REAL,
    cleared_at  TEXT,
    acked_at    TEXT,
    acked_by    TEXT,
    comment     TEXT,
    residuals   TEXT,
    thresholds  TEXT
);
CREATE INDEX alarms_vehicle ON alarms (vehicle, id);
CREATE INDEX alarms_status ON alarms (status, id);
-- At most one active alarm of a kind (and actuator) per vehicle.
CREATE UNIQUE INDEX alarms_one_active ON alarms (vehicle, kind, COALESCE(actuator, 0)) WHERE active = 1;

-- Every alarm change, in the order it was committed: the replay log of /alarms/stream.
CREATE TABLE alarm_events (
    seq         INTEGER PRIMARY KEY,
    alarm_id    INTEGER NOT NULL,
    event       TEXT NOT NULL,
    alarm       TEXT NOT NULL
);
