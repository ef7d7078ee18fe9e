-- The flight recorder's trace of an alarm: residuals, thresholds and pose from 10 s before
-- the raise to 5 s after (JSON), written at the raise and completed when the 5 s have passed.
CREATE TABLE alarm_traces (
    alarm_id  INTEGER PRIMARY KEY REFERENCES alarms (id),
    raised_t  REAL NOT NULL,
    trace     TEXT NOT NULL
);
