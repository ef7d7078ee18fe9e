-- Whether each vehicle is expected to work (no row: in service): in maintenance its alarms
-- are silenced, retired it raises no stale alarm. Who set it, why and when (ms since the
-- Unix epoch).
CREATE TABLE vehicle_service (
    vehicle  TEXT PRIMARY KEY,
    state    TEXT NOT NULL CHECK (state IN ('in_service', 'maintenance', 'retired')),
    comment  TEXT,
    set_by   TEXT NOT NULL,
    since_ms BIGINT NOT NULL
);
