-- Who is on an alarm, and what operators say of it: `assignee` on the alarm, and on the
-- events operators make (noted, assigned) their remark, as JSON {at, by, text}: the alarm's
-- story is its events.
ALTER TABLE alarms ADD COLUMN assignee TEXT;
ALTER TABLE alarm_events ADD COLUMN remark TEXT;
