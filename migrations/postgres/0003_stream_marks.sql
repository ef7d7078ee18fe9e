-- In a cluster, the last alarm change of each vehicle committed from its sample stream: the
-- stream sequence of the message that caused it and its place among that message's changes.
-- A new owner replaying the stream after a handoff skips every change at or before it, so
-- that nothing is raised twice (the store's idempotency key).
CREATE TABLE stream_marks (
    vehicle TEXT PRIMARY KEY,
    seq     BIGINT NOT NULL,
    idx     INTEGER NOT NULL
);
