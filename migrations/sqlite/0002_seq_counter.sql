-- The event log's seq is taken from this one row inside the committing transaction: its
-- lock orders committing writers, so seq order is commit order.
CREATE TABLE alarm_seq (
    id    INTEGER PRIMARY KEY CHECK (id = 1),
    last  INTEGER NOT NULL
);
INSERT INTO alarm_seq (id, last) SELECT 1, COALESCE(MAX(seq), 0) FROM alarm_events;
