-- The size of an actuator fault (its torque and standard error, N·m) and the isolation's
-- confidence, as last estimated while the alarm was active.
ALTER TABLE alarms ADD COLUMN magnitude_torque DOUBLE PRECISION;
ALTER TABLE alarms ADD COLUMN magnitude_std DOUBLE PRECISION;
ALTER TABLE alarms ADD COLUMN confidence DOUBLE PRECISION;
