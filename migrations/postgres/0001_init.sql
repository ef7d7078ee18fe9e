-- Vehicles: configuration and the hash of the device token (never the token itself).
CREATE TABLE vehicles (
    id          TEXT PRIMARY KEY NOT NULL,
    config      TEXT NOT NULL,
    token_hash  TEXT NOT NULL,
    created_at  TEXT NOT NULL,
    updated_at  TEXT NOT NULL
);

-- Alarms, one row per occurrence; a repeat of an active alarm updates its row. Integers are
-- BIGINT and reals DOUBLE PRECISION so that both backends decode the same Rust types; server
-- times are RFC 3339 UTC text, which sorts.
CREATE TABLE alarms (
    id          BIGINT GENERATED ALWAYS AS IDENTITY PRIMARY KEY,
    seq         BIGINT NOT NULL,
    vehicle     TEXT NOT NULL,
    kind        TEXT NOT NULL,
    actuator    BIGINT,
    status      TEXT NOT NULL,
    active      BIGINT NOT NULL,
    raised_t    DOUBLE PRECISION,
    raised_at   TEXT NOT NULL,
    cleared_t   DOUBLE PRECISION,
    cleared_at  TEXT,
    acked_at    TEXT,
    acked_by    TEXT,
    comment     TEXT,
    residuals   TEXT,
    thresholds  TEXT
);
CREATE INDEX alarms_vehicle ON alarms (vehicle, id);
CREATE INDEX alarms_status ON alarms (status, id);
CREATE INDEX alarms_raised_at ON alarms (raised_at);
-- At most one active alarm of a kind (and actuator) per vehicle. An upsert's ON CONFLICT
-- target must repeat this WHERE.
CREATE UNIQUE INDEX alarms_one_active ON alarms (vehicle, kind, (COALESCE(actuator, 0))) WHERE active = 1;

-- Every alarm change, in the order it was committed: the replay log of /alarms/stream.
CREATE TABLE alarm_events (
    seq         BIGINT PRIMARY KEY,
    alarm_id    BIGINT NOT NULL,
    event       TEXT NOT NULL,
    alarm       TEXT NOT NULL
);

-- The event log's seq is taken from this one row inside the committing transaction: its
-- row lock orders committing writers (several nodes share one database), so seq order is
-- commit order and a reader never sees seq n + 1 before seq n.
CREATE TABLE alarm_seq (
    id    BIGINT PRIMARY KEY CHECK (id = 1),
    last  BIGINT NOT NULL
);
INSERT INTO alarm_seq (id, last) VALUES (1, 0);
