-- Silences: while one is in force (starts_ms <= now < ends_ms, or ended_ms if it was ended
-- early), the alarms it covers (its vehicles: an id, a prefix ending in `*`, or `*`; a
-- kind and an actuator, or any) are stored and shown but not notified. Times are ms since the
-- Unix epoch.
CREATE TABLE silences (
    id         BIGSERIAL PRIMARY KEY,
    vehicles   TEXT NOT NULL,
    kind       TEXT,
    actuator   BIGINT,
    starts_ms  BIGINT NOT NULL,
    ends_ms    BIGINT NOT NULL,
    comment    TEXT NOT NULL,
    created_by TEXT NOT NULL,
    created_ms BIGINT NOT NULL,
    ended_ms   BIGINT
);
CREATE INDEX silences_ends ON silences (ends_ms);
