-- Each vehicle's friction as the detector saw it, once a minute of streaming: the estimate
-- β̂ with its standard error, the β̄ in use, where that comes from and how much the motion
-- told. Kept for a retention period (--friction-retention-days), then deleted. `at_ms` is the
-- server time, milliseconds since the Unix epoch; `t` the vehicle's.
CREATE TABLE friction_history (
    vehicle    TEXT NOT NULL,
    at_ms      BIGINT NOT NULL,
    t          DOUBLE PRECISION,
    estimate   DOUBLE PRECISION,
    std_error  DOUBLE PRECISION,
    nominal    DOUBLE PRECISION NOT NULL,
    source     TEXT NOT NULL,
    excitation TEXT NOT NULL,
    PRIMARY KEY (vehicle, at_ms)
);
CREATE INDEX friction_history_at ON friction_history (at_ms);
