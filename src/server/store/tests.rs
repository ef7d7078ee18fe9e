//! Every store test runs on both backends, each on a scratch database of its own.

use super::scratch::execute;
use super::*;
use crate::alarm::EventKind;
use crate::on_both_backends;
use crate::server::recorder::TracePoint;

pub(crate) fn raise(vehicle: &str, kind: AlarmKind) -> Change {
    Change::Raise {
        vehicle: vehicle.into(),
        kind,
        t: Some(1.5),
        residuals: Some([0.1, 0.2, 0.01, 0.3]),
        thresholds: Some([0.05; 4]),
        assessment: Assessment {
            magnitude: None,
            confidence: kind.actuator().map(|_| 0.875),
        },
        trace: None,
    }
}

/// Commits one batch, expecting the transaction to succeed.
async fn commit(store: &Store, changes: &[Change]) -> Vec<Result<Vec<Entry>, StoreError>> {
    store
        .commit(changes, "2026-12-13T08:00:00.000Z")
        .await
        .unwrap()
}

fn events(r: &[Result<Vec<Entry>, StoreError>]) -> Vec<(i64, EventKind)> {
    r.iter()
        .flat_map(|e| e.as_ref().unwrap().iter().map(|e| (e.seq, e.event)))
        .collect()
}

on_both_backends!(
    tokens_are_named_once_revoked_once_and_their_use_only_moves_forward,
    a_change_and_its_audit_entry_commit_together_and_the_audit_is_append_only,
    migrations_are_listed_applied_once_and_checked,
    one_active_alarm_per_vehicle_kind_and_actuator,
    events_replay_by_seq_in_order,
    acks_change_the_status_and_keep_the_first_time,
    a_failing_change_does_not_drop_its_batch,
    clear_all_clears_every_active_alarm_of_a_vehicle,
    vehicles_are_inserted_updated_and_deleted,
    filters_and_cursor_select_the_history,
    concurrent_writers_never_show_a_reader_a_gap,
    a_new_alarm_keeps_its_trace_and_the_completion_replaces_it,
    a_sequenced_change_commits_once_at_its_stream_position,
    a_fault_is_sized_at_its_raise_and_resized_while_active,
    since_compares_instants_whatever_the_fraction_or_offset,
);

/// Alarms raised at .000, .500 and .999 of one second, listed `since` that second spelled
/// several ways: times compare as instants (as text, `'.'` sorts before `'Z'`, and
/// `…48Z` dropped the alarm of `…48.595Z`).
async fn since_compares_instants_whatever_the_fraction_or_offset(db: Database) {
    let s = Store::open(&db, 4).await.unwrap();
    for (vehicle, at) in [
        ("v000", "2026-12-24T23:36:48.000Z"),
        ("v500", "2026-12-24T23:36:48.500Z"),
        ("v999", "2026-12-24T23:36:48.999Z"),
    ] {
        s.commit(&[raise(vehicle, AlarmKind::Stale)], at)
            .await
            .unwrap();
    }
    let listed = async |since: &str| {
        let q = AlarmQuery {
            since: Some(crate::server::clock::parse_rfc3339_utc(since).unwrap()),
            limit: 100,
            ..AlarmQuery::default()
        };
        let mut v: Vec<String> = s
            .alarms(&q)
            .await
            .unwrap()
            .into_iter()
            .map(|a| a.vehicle)
            .collect();
        v.sort();
        v
    };
    let all = ["v000", "v500", "v999"];
    for (since, expected) in [
        ("2026-12-24T23:36:48Z", &all[..]),
        ("2026-12-24T23:36:48+00:00", &all[..]),
        ("2026-12-24T23:36:48.000Z", &all[..]),
        ("2026-12-24T23:36:48.5Z", &all[1..]),
        ("2026-12-24T23:36:48.500+00:00", &all[1..]),
        ("2026-12-24T23:36:48.501Z", &all[2..]),
        ("2026-12-24T23:36:48.999Z", &all[2..]),
        ("2026-12-24T23:36:49Z", &[]),
        ("2026-12-24T23:36:47.999Z", &all[..]),
    ] {
        assert_eq!(listed(since).await, expected, "since {since}");
    }
    // The stored text is the one fixed format, whatever the spelling it came in.
    let raised = s
        .alarms(&AlarmQuery {
            limit: 100,
            ..AlarmQuery::default()
        })
        .await
        .unwrap();
    let mut at: Vec<String> = raised.iter().map(|a| a.raised_at.clone()).collect();
    at.sort();
    assert_eq!(
        at,
        [
            "2026-12-24T23:36:48.000Z",
            "2026-12-24T23:36:48.500Z",
            "2026-12-24T23:36:48.999Z"
        ]
    );
}

/// A raise stores its size and confidence; a resize of the active alarm is an `updated`
/// event that changes the size alone; a resize of an alarm no longer active does nothing.
async fn a_fault_is_sized_at_its_raise_and_resized_while_active(db: Database) {
    let s = Store::open(&db, 4).await.unwrap();
    let a3 = AlarmKind::Actuator(3);
    let r = commit(&s, &[raise("ugv1", a3)]).await;
    let raised = &r[0].as_ref().unwrap()[0].alarm;
    assert_eq!((raised.magnitude, raised.confidence), (None, Some(0.875)));
    let size = Magnitude {
        torque: -0.3125,
        std: 0.0234375,
    };
    let resize = |magnitude| Change::Resize {
        vehicle: "ugv1".into(),
        kind: a3,
        magnitude,
    };
    let r = commit(&s, &[resize(size)]).await;
    assert_eq!(events(&r), [(2, EventKind::Updated)]);
    let a = s.alarm(raised.id).await.unwrap().unwrap();
    assert_eq!((a.magnitude, a.confidence), (Some(size), Some(0.875)));
    assert_eq!((a.residuals, a.status), (raised.residuals, raised.status));
    // The event log carries the alarm as it was after the event.
    let logged = s.events_since(1, 10).await.unwrap();
    assert_eq!(logged[0].alarm.magnitude, Some(size));
    let clear = Change::Clear {
        vehicle: "ugv1".into(),
        kind: a3,
        t: Some(9.0),
    };
    let r = commit(
        &s,
        &[
            clear,
            resize(Magnitude {
                torque: 1.0,
                ..size
            }),
        ],
    )
    .await;
    assert_eq!(events(&r), [(3, EventKind::Cleared)]);
    let a = s.alarm(raised.id).await.unwrap().unwrap();
    assert_eq!(
        a.magnitude,
        Some(size),
        "the cleared alarm keeps its last size"
    );
}

/// What a new owner replays after a handoff: changes at or before the vehicle's last
/// committed stream position are skipped (no event, no seq), later ones commit.
async fn a_sequenced_change_commits_once_at_its_stream_position(db: Database) {
    let s = Store::open(&db, 4).await.unwrap();
    let at = |vehicle: &str, seq, index, change| Change::Sequenced {
        vehicle: vehicle.into(),
        origin: StreamPosition { seq, index },
        change: Box::new(change),
    };
    let a2 = AlarmKind::Actuator(2);
    let clear = |vehicle: &str| Change::Clear {
        vehicle: vehicle.into(),
        kind: a2,
        t: Some(9.0),
    };
    let r = commit(
        &s,
        &[
            at("ugv1", 10, 0, raise("ugv1", a2)),
            at("ugv1", 10, 1, clear("ugv1")),
        ],
    )
    .await;
    assert_eq!(
        events(&r),
        [(1, EventKind::Raised), (2, EventKind::Cleared)]
    );
    // The replay of both, and of the first alone: nothing, not even an update.
    let r = commit(
        &s,
        &[
            at("ugv1", 10, 0, raise("ugv1", a2)),
            at("ugv1", 10, 1, clear("ugv1")),
        ],
    )
    .await;
    assert_eq!(events(&r), []);
    let r = commit(&s, &[at("ugv1", 9, 5, raise("ugv1", a2))]).await;
    assert_eq!(events(&r), []);
    assert_eq!(s.last_seq().await.unwrap(), 2);
    // Later in the stream, or another vehicle at the same place: committed.
    let r = commit(
        &s,
        &[
            at("ugv1", 10, 2, raise("ugv1", a2)),
            at("ugv2", 10, 0, raise("ugv2", a2)),
        ],
    )
    .await;
    assert_eq!(events(&r), [(3, EventKind::Raised), (4, EventKind::Raised)]);
    let r = commit(&s, &[at("ugv1", 11, 0, raise("ugv1", a2))]).await;
    assert_eq!(events(&r), [(5, EventKind::Updated)]);
}

fn trace(raised_t: f64, points: usize, complete: bool) -> Box<Trace> {
    let point = |k: usize| TracePoint {
        t: raised_t - 10.0 + k as f64 * 0.05,
        residuals: [0.01, 0.02, 0.03, k as f32],
        thresholds: [0.05; 4],
        pose: [1.0, 2.0, 0.5],
    };
    Box::new(Trace {
        raised_t,
        complete,
        points: (0..points).map(point).collect(),
    })
}

async fn a_new_alarm_keeps_its_trace_and_the_completion_replaces_it(db: Database) {
    let s = Store::open(&db, 4).await.unwrap();
    let a2 = AlarmKind::Actuator(2);
    let with_trace = |t: f64, n: usize| Change::Raise {
        vehicle: "ugv1".into(),
        kind: a2,
        t: Some(t),
        residuals: Some([0.1, 0.2, 0.01, 0.3]),
        thresholds: Some([0.05; 4]),
        assessment: Assessment::default(),
        trace: Some(trace(t, n, false)),
    };
    let r = commit(&s, &[with_trace(30.5, 201)]).await;
    let id = r[0].as_ref().unwrap()[0].alarm.id;
    assert_eq!(s.trace(id).await.unwrap(), Some(*trace(30.5, 201, false)));
    // A refresh of the active alarm keeps the first raise's trace.
    commit(&s, &[with_trace(31.0, 3)]).await;
    assert_eq!(s.trace(id).await.unwrap(), Some(*trace(30.5, 201, false)));
    // The completion writes no event and replaces the partial trace.
    let before = s.last_seq().await.unwrap();
    let done = Change::Trace {
        vehicle: "ugv1".into(),
        kind: a2,
        trace: trace(30.5, 301, true),
    };
    let r = commit(&s, &[done]).await;
    assert_eq!(events(&r), vec![]);
    assert_eq!(s.last_seq().await.unwrap(), before);
    assert_eq!(s.trace(id).await.unwrap(), Some(*trace(30.5, 301, true)));
    // Another vehicle's, or another raise time's, completion touches nothing.
    for (vehicle, t) in [("ugv2", 30.5), ("ugv1", 99.0)] {
        let other = Change::Trace {
            vehicle: vehicle.into(),
            kind: a2,
            trace: trace(t, 1, true),
        };
        commit(&s, &[other]).await;
    }
    assert_eq!(s.trace(id).await.unwrap(), Some(*trace(30.5, 301, true)));
    // A stale alarm has none.
    let r = commit(&s, &[raise("ugv3", AlarmKind::Stale)]).await;
    let stale = r[0].as_ref().unwrap()[0].alarm.id;
    assert_eq!(s.trace(stale).await.unwrap(), None);
}

async fn migrations_are_listed_applied_once_and_checked(db: Database) {
    let s = Store::open(&db, 4).await.unwrap();
    let all = s.migrations().await.unwrap();
    assert!(!all.is_empty());
    assert!(
        all.iter().all(|m| m.state == MigrationState::Applied),
        "{all:?}"
    );
    // Applying again changes nothing.
    s.migrate().await.unwrap();
    assert_eq!(s.migrations().await.unwrap().len(), all.len());
    assert_eq!(s.last_seq().await.unwrap(), 0);
    // A migration edited after it was applied is reported, not silently re-run.
    execute(
        &db,
        match db {
            Database::Sqlite(_) => "UPDATE _sqlx_migrations SET checksum = X'00' WHERE version = 1",
            Database::Postgres(_) => {
                "UPDATE _sqlx_migrations SET checksum = decode('00', 'hex') WHERE version = 1"
            }
        },
    )
    .await
    .unwrap();
    let changed = s.migrations().await.unwrap();
    assert_eq!(changed[0].state, MigrationState::Changed, "{changed:?}");
}

async fn one_active_alarm_per_vehicle_kind_and_actuator(db: Database) {
    let s = Store::open(&db, 4).await.unwrap();
    let a3 = AlarmKind::Actuator(3);
    let r = commit(
        &s,
        &[
            raise("ugv1", a3),
            raise("ugv1", a3),
            raise("ugv1", AlarmKind::Actuator(2)),
            raise("ugv2", a3),
        ],
    )
    .await;
    assert_eq!(
        events(&r),
        [
            (1, EventKind::Raised),
            (2, EventKind::Updated),
            (3, EventKind::Raised),
            (4, EventKind::Raised)
        ]
    );
    let active = s
        .alarms(&AlarmQuery {
            vehicle: Some("ugv1".into()),
            status: Some(StatusFilter::Active),
            limit: 10,
            ..AlarmQuery::default()
        })
        .await
        .unwrap();
    assert_eq!(active.len(), 2);
    // The index refuses a second active row even from outside the alarm log.
    let dup = execute(
        &db,
        "INSERT INTO alarms (seq, vehicle, kind, actuator, status, active, raised_at) \
             VALUES (99, 'ugv1', 'actuator_fault', 3, 'ACTIVE_UNACK', 1, 'x')",
    )
    .await;
    assert!(dup.is_err());
    // Cleared, the kind may be raised again: a new alarm.
    let clear = Change::Clear {
        vehicle: "ugv1".into(),
        kind: a3,
        t: Some(9.0),
    };
    let r = commit(&s, &[clear.clone(), clear, raise("ugv1", a3)]).await;
    assert_eq!(
        events(&r),
        [(5, EventKind::Cleared), (6, EventKind::Raised)]
    );
    assert!(
        r[1].as_ref().unwrap().is_empty(),
        "clearing nothing is no event"
    );
    let new = &r[2].as_ref().unwrap()[0].alarm;
    assert_ne!(new.id, active.iter().find(|a| a.kind == a3).unwrap().id);
}

async fn events_replay_by_seq_in_order(db: Database) {
    let s = Store::open(&db, 4).await.unwrap();
    for k in 0..30 {
        commit(&s, &[raise(&format!("v{k}"), AlarmKind::Unisolated)]).await;
    }
    let all = s.events_since(0, 1000).await.unwrap();
    let seqs: Vec<i64> = all.iter().map(|e| e.seq).collect();
    assert_eq!(seqs, (1..=30).collect::<Vec<_>>());
    assert_eq!(s.last_seq().await.unwrap(), 30);
    let page = s.events_since(10, 5).await.unwrap();
    let seqs: Vec<i64> = page.iter().map(|e| e.seq).collect();
    assert_eq!(seqs, [11, 12, 13, 14, 15]);
    assert_eq!(page[0].alarm.vehicle, "v10");
    assert_eq!(page[0].alarm.kind, AlarmKind::Unisolated);
    assert_eq!(page[0].alarm.residuals, Some([0.1, 0.2, 0.01, 0.3]));
}

async fn acks_change_the_status_and_keep_the_first_time(db: Database) {
    let s = Store::open(&db, 4).await.unwrap();
    let r = commit(&s, &[raise("ugv1", AlarmKind::Actuator(1))]).await;
    let id = r[0].as_ref().unwrap()[0].alarm.id;
    let ack = |by: &str| Change::Ack {
        id,
        by: by.into(),
        comment: Some("checked".into()),
        audit: None,
    };
    let r = commit(&s, &[ack("ana")]).await;
    let a = &r[0].as_ref().unwrap()[0].alarm;
    assert_eq!(a.status, AlarmStatus::ActiveAck);
    assert_eq!(a.acked_by.as_deref(), Some("ana"));
    let first = a.acked_at.clone();
    let r = commit(
        &s,
        &[
            Change::Clear {
                vehicle: "ugv1".into(),
                kind: AlarmKind::Actuator(1),
                t: Some(3.0),
            },
            Change::Ack {
                id: 999,
                by: "ana".into(),
                comment: None,
                audit: None,
            },
        ],
    )
    .await;
    assert_eq!(
        r[0].as_ref().unwrap()[0].alarm.status,
        AlarmStatus::ClearedAck
    );
    assert!(
        r[1].as_ref().unwrap().is_empty(),
        "an unknown id is no event"
    );
    let stored = s.alarm(id).await.unwrap().unwrap();
    assert_eq!(stored.acked_at, first);
    assert_eq!(stored.comment.as_deref(), Some("checked"));
    assert_eq!(stored.cleared_t, Some(3.0));
    assert_eq!(s.last_seq().await.unwrap(), 3, "the unknown id took no seq");
    // A second acknowledgement rewrites none of the first's audit fields and is no event.
    let r = commit(&s, &[ack("bob")]).await;
    assert!(r[0].as_ref().unwrap().is_empty());
    let again = s.alarm(id).await.unwrap().unwrap();
    assert_eq!(
        (
            again.acked_by.as_deref(),
            again.acked_at,
            again.comment.as_deref()
        ),
        (Some("ana"), first, Some("checked"))
    );
    assert_eq!(s.last_seq().await.unwrap(), 3);
}

async fn a_failing_change_does_not_drop_its_batch(db: Database) {
    let s = Store::open(&db, 4).await.unwrap();
    execute(&db, match db {
        Database::Sqlite(_) => {
            "CREATE TRIGGER refuse BEFORE INSERT ON alarms WHEN NEW.vehicle = 'bad' \
             BEGIN SELECT RAISE(ABORT, 'refused'); END"
        }
        Database::Postgres(_) => {
            "CREATE FUNCTION refuse() RETURNS trigger LANGUAGE plpgsql AS $$ \
             BEGIN IF NEW.vehicle = 'bad' THEN RAISE EXCEPTION 'refused'; END IF; RETURN NEW; END $$; \
             CREATE TRIGGER refuse BEFORE INSERT ON alarms FOR EACH ROW EXECUTE FUNCTION refuse();"
        }
    })
    .await
    .unwrap();
    let r = commit(
        &s,
        &[
            raise("ugv1", AlarmKind::Actuator(1)),
            raise("bad", AlarmKind::Actuator(1)),
            raise("ugv2", AlarmKind::Actuator(2)),
        ],
    )
    .await;
    assert!(r[1].is_err());
    let seqs: Vec<i64> = [&r[0], &r[2]]
        .iter()
        .map(|e| e.as_ref().unwrap()[0].seq)
        .collect();
    assert_eq!(seqs, [1, 2], "no gap where the failed change was");
    let logged = s.events_since(0, 10).await.unwrap();
    let who: Vec<&str> = logged.iter().map(|e| e.alarm.vehicle.as_str()).collect();
    assert_eq!(who, ["ugv1", "ugv2"]);
    assert_eq!(s.last_seq().await.unwrap(), 2);
}

async fn clear_all_clears_every_active_alarm_of_a_vehicle(db: Database) {
    let s = Store::open(&db, 4).await.unwrap();
    commit(
        &s,
        &[
            raise("ugv1", AlarmKind::Actuator(4)),
            raise("ugv1", AlarmKind::Stale),
            raise("ugv2", AlarmKind::Stale),
        ],
    )
    .await;
    let r = commit(
        &s,
        &[Change::ClearAll {
            vehicle: "ugv1".into(),
        }],
    )
    .await;
    assert_eq!(
        events(&r),
        [(4, EventKind::Cleared), (5, EventKind::Cleared)]
    );
    let active = s
        .alarms(&AlarmQuery {
            status: Some(StatusFilter::Active),
            limit: 10,
            ..AlarmQuery::default()
        })
        .await
        .unwrap();
    let who: Vec<&str> = active.iter().map(|a| a.vehicle.as_str()).collect();
    assert_eq!(who, ["ugv2"]);
}

async fn vehicles_are_inserted_updated_and_deleted(db: Database) {
    let s = Store::open(&db, 4).await.unwrap();
    let row = |id: &str| VehicleRow {
        id: id.into(),
        config: r#"{"friction":1.2}"#.into(),
        token_hash: "ab".repeat(32),
        created_at: "2026-12-13T08:00:00.000Z".into(),
    };
    s.insert_vehicle(&row("ugv2"), None).await.unwrap();
    s.insert_vehicle(&row("ugv1"), None).await.unwrap();
    assert!(
        s.insert_vehicle(&row("ugv1"), None).await.is_err(),
        "ids are unique"
    );
    assert!(
        s.update_vehicle("ugv1", r#"{"friction":0.8}"#, "later", None)
            .await
            .unwrap()
    );
    assert!(
        !s.update_vehicle("nobody", "{}", "later", None)
            .await
            .unwrap()
    );
    let all = s.vehicles().await.unwrap();
    let ids: Vec<&str> = all.iter().map(|v| v.id.as_str()).collect();
    assert_eq!(ids, ["ugv1", "ugv2"]);
    assert_eq!(all[0].config, r#"{"friction":0.8}"#);
    assert_eq!(all[0].created_at, "2026-12-13T08:00:00.000Z");
    assert!(s.delete_vehicle("ugv2", None).await.unwrap());
    assert!(!s.delete_vehicle("ugv2", None).await.unwrap());
    assert_eq!(s.vehicles().await.unwrap().len(), 1);
}

async fn filters_and_cursor_select_the_history(db: Database) {
    let s = Store::open(&db, 4).await.unwrap();
    let mut changes = Vec::new();
    for k in 0..6 {
        changes.push(raise(
            &format!("v{}", k / 4),
            AlarmKind::Actuator(k % 4 + 1),
        ));
    }
    changes.push(raise("v0", AlarmKind::Stale));
    commit(&s, &changes).await;
    commit(
        &s,
        &[Change::Clear {
            vehicle: "v0".into(),
            kind: AlarmKind::Stale,
            t: None,
        }],
    )
    .await;
    let q = |f: fn(&mut AlarmQuery)| {
        let mut q = AlarmQuery {
            limit: 100,
            ..AlarmQuery::default()
        };
        f(&mut q);
        q
    };
    let ids = |v: Vec<Alarm>| v.into_iter().map(|a| a.id).collect::<Vec<_>>();
    let all = ids(s.alarms(&q(|_| {})).await.unwrap());
    assert_eq!(all.len(), 7);
    assert!(all.windows(2).all(|w| w[0] > w[1]), "newest first");
    let v0 = s
        .alarms(&q(|q| q.vehicle = Some("v0".into())))
        .await
        .unwrap();
    assert_eq!(v0.len(), 5);
    let stale = s
        .alarms(&q(|q| q.kind = Some(KindName::Stale)))
        .await
        .unwrap();
    assert_eq!(stale.len(), 1);
    assert_eq!(stale[0].status, AlarmStatus::ClearedUnack);
    let cleared = s
        .alarms(&q(|q| q.status = Some(StatusFilter::Cleared)))
        .await
        .unwrap();
    assert_eq!(ids(cleared), ids(stale));
    let unack = s
        .alarms(&q(|q| {
            q.status = Some(StatusFilter::Is(AlarmStatus::ActiveUnack))
        }))
        .await
        .unwrap();
    assert_eq!(unack.len(), 6);
    fn at(text: &str) -> Option<std::time::SystemTime> {
        crate::server::clock::parse_rfc3339_utc(text)
    }
    let none = s
        .alarms(&q(|q| q.since = at("2027-01-01T00:00:00Z")))
        .await
        .unwrap();
    assert!(none.is_empty());
    // Every alarm was raised at 08:00:00.000Z: a bound of that second, with or without its
    // fraction, takes them all (as text, '.' sorts before 'Z' and took none); a millisecond
    // later, none.
    let every = s.alarms(&q(|_| {})).await.unwrap();
    for bound in [
        "2026-12-13T08:00:00Z",
        "2026-12-13T08:00:00.000Z",
        "2026-12-13T08:00:00+00:00",
    ] {
        let query = AlarmQuery {
            since: at(bound),
            limit: 100,
            ..AlarmQuery::default()
        };
        let got = s.alarms(&query).await.unwrap();
        assert_eq!(ids(got), ids(every.clone()), "{bound}");
    }
    let later = s
        .alarms(&q(|q| q.since = at("2026-12-13T08:00:00.001Z")))
        .await
        .unwrap();
    assert!(later.is_empty());
    // Pages of three, by cursor, cover the history once.
    let mut seen = Vec::new();
    let mut cursor = None;
    loop {
        let page = s
            .alarms(&AlarmQuery {
                before_id: cursor,
                limit: 3,
                ..AlarmQuery::default()
            })
            .await
            .unwrap();
        let Some(last) = page.last() else { break };
        cursor = Some(last.id);
        seen.extend(ids(page));
    }
    assert_eq!(seen, all);
}

/// Several stores (as several servers would) commit at once while a reader follows the log:
/// the reader must see every seq, in order, never one before an earlier one has committed.
async fn concurrent_writers_never_show_a_reader_a_gap(db: Database) {
    let s = Store::open(&db, 4).await.unwrap();
    const WRITERS: usize = 4;
    const BATCHES: usize = 40;
    const PER_BATCH: usize = 3;
    let total = (WRITERS * BATCHES * PER_BATCH) as i64;
    let mut writers = Vec::new();
    for w in 0..WRITERS {
        // Each writer on its own pool: its own connections, like another node.
        let store = Store::open(&db, 2).await.unwrap();
        writers.push(tokio::spawn(async move {
            for b in 0..BATCHES {
                let changes: Vec<Change> = (0..PER_BATCH)
                    .map(|k| raise(&format!("w{w}-b{b}-{k}"), AlarmKind::Actuator(1)))
                    .collect();
                let r = store.commit(&changes, "2026-12-13T08:00:00.000Z").await;
                for change in r.unwrap() {
                    change.unwrap();
                }
                tokio::task::yield_now().await;
            }
            store.close().await;
        }));
    }
    let mut last = 0;
    let mut order = Vec::new();
    while last < total {
        let done = writers.iter().all(|w| w.is_finished());
        let page = s.events_since(last, 50).await.unwrap();
        assert!(
            !(page.is_empty() && done),
            "every writer is done, but the log stops at seq {last} of {total}"
        );
        if page.is_empty() {
            tokio::task::yield_now().await;
        }
        for e in page {
            assert_eq!(
                e.seq,
                last + 1,
                "a reader after seq {last} saw seq {}",
                e.seq
            );
            assert_eq!(e.alarm.seq, e.seq);
            last = e.seq;
            order.push(e.alarm.vehicle);
        }
    }
    for w in writers {
        w.await.unwrap();
    }
    assert_eq!(s.last_seq().await.unwrap(), total);
    // Each writer's own batches appear in the order it committed them.
    for w in 0..WRITERS {
        let mine: Vec<&String> = order
            .iter()
            .filter(|v| v.starts_with(&format!("w{w}-")))
            .collect();
        let expected: Vec<String> = (0..BATCHES)
            .flat_map(|b| (0..PER_BATCH).map(move |k| format!("w{w}-b{b}-{k}")))
            .collect();
        assert_eq!(mine.len(), expected.len());
        assert!(mine.iter().zip(&expected).all(|(a, b)| *a == b));
    }
}

fn token_row(name: &str, hash: &str) -> TokenRow {
    TokenRow {
        id: 0,
        name: name.into(),
        role: crate::server::records::Role::Operator,
        vehicles: Some("site_a-".into()),
        secret_hash: hash.into(),
        created_ms: 1_000,
        expires_ms: Some(9_000),
        revoked_ms: None,
        last_used_ms: None,
    }
}

fn entry(actor: &str, action: &str, target: &str) -> AuditEntry {
    AuditEntry {
        id: 0,
        at_ms: 5_000,
        actor: actor.into(),
        role: Some(crate::server::records::Role::Admin),
        action: action.into(),
        target: target.into(),
        detail: Some(r#"{"why":"test"}"#.into()),
        outcome: crate::server::records::Outcome::Ok,
    }
}

async fn tokens_are_named_once_revoked_once_and_their_use_only_moves_forward(db: Database) {
    let s = Store::open(&db, 4).await.unwrap();
    let made = entry("root", "create_token", "tokens");
    let alice = s
        .insert_token(&token_row("alice", "h1"), &made)
        .await
        .unwrap();
    let e = s.insert_token(&token_row("alice", "h2"), &made).await;
    assert!(matches!(e, Err(StoreError::Duplicate(_))), "{e:?}");
    let audit = s
        .audit_page(&AuditQuery {
            limit: 10,
            ..AuditQuery::default()
        })
        .await
        .unwrap();
    // The refused insert left no entry; the made one names its new id.
    assert_eq!(audit.len(), 1);
    assert_eq!(audit[0].target, format!("tokens/{alice}"));
    assert_eq!(s.token_by_hash("h1").await.unwrap().unwrap().name, "alice");
    assert!(s.token_by_hash("h2").await.unwrap().is_none());
    s.touch_tokens(&[(alice, 7_000)]).await.unwrap();
    s.touch_tokens(&[(alice, 6_000)]).await.unwrap();
    let revoke = entry("root", "revoke_token", &format!("tokens/{alice}"));
    assert_eq!(
        s.revoke_token(alice, 8_000, &revoke)
            .await
            .unwrap()
            .as_deref(),
        Some("h1")
    );
    assert_eq!(s.revoke_token(alice, 8_500, &revoke).await.unwrap(), None);
    let row = s.token_by_hash("h1").await.unwrap().unwrap();
    assert_eq!(
        (row.last_used_ms, row.revoked_ms, row.vehicles.as_deref()),
        (Some(7_000), Some(8_000), Some("site_a-"))
    );
    // A revoked name is free again.
    let again = s
        .insert_token(&token_row("alice", "h3"), &made)
        .await
        .unwrap();
    assert!(again > alice);
    assert_eq!(s.tokens().await.unwrap().len(), 2);
    let page = AuditQuery {
        limit: 10,
        ..AuditQuery::default()
    };
    assert_eq!(s.audit_page(&page).await.unwrap().len(), 3);
    s.close().await;
}

async fn a_change_and_its_audit_entry_commit_together_and_the_audit_is_append_only(db: Database) {
    let s = Store::open(&db, 4).await.unwrap();
    let r = commit(&s, &[raise("site_a-1", AlarmKind::Actuator(2))]).await;
    let id = r[0].as_ref().unwrap()[0].alarm.id;
    let ack = |id| Change::Ack {
        id,
        by: "alice".into(),
        comment: None,
        audit: Some(Box::new(entry(
            "alice",
            "ack_alarm",
            &format!("alarms/{id}"),
        ))),
    };
    commit(&s, &[ack(id), ack(999)]).await;
    // Unchanged rows write no entry: a second ack, an unknown alarm, a missing vehicle.
    commit(&s, &[ack(id)]).await;
    let e = entry("root", "delete_vehicle", "vehicles/nobody");
    assert!(!s.delete_vehicle("nobody", Some(&e)).await.unwrap());
    let v = VehicleRow {
        id: "siteXa-2".into(),
        config: "{}".into(),
        token_hash: "t".into(),
        created_at: "now".into(),
    };
    let e = entry("root", "register_vehicle", "vehicles/siteXa-2");
    s.insert_vehicle(&v, Some(&e)).await.unwrap();
    let page = |q: AuditQuery| {
        let s = s.clone();
        async move { s.audit_page(&AuditQuery { limit: 10, ..q }).await.unwrap() }
    };
    let all = page(AuditQuery::default()).await;
    let targets: Vec<String> = all.iter().map(|e| e.target.clone()).collect();
    assert_eq!(
        targets,
        ["vehicles/siteXa-2".to_string(), format!("alarms/{id}")],
        "newest first"
    );
    let by = |a: &str| AuditQuery {
        actor: Some(a.into()),
        ..AuditQuery::default()
    };
    assert_eq!(page(by("alice")).await.len(), 1);
    assert_eq!(page(by("bob")).await.len(), 0);
    // A target ending in `/` is every target under it; any other, that one.
    let under = |t: &str| AuditQuery {
        target: Some(t.into()),
        ..AuditQuery::default()
    };
    assert_eq!(page(under("vehicles/")).await.len(), 1);
    assert_eq!(page(under("vehicles/siteXa-2")).await.len(), 1);
    assert_eq!(page(under("vehicles/siteXa")).await.len(), 0);
    assert_eq!(page(under("vehicles")).await.len(), 0);
    let first = all[0].id;
    let older = AuditQuery {
        before_id: Some(first),
        ..AuditQuery::default()
    };
    assert_eq!(page(older).await.len(), 1);
    let since = AuditQuery {
        since_ms: Some(5_001),
        ..AuditQuery::default()
    };
    assert_eq!(page(since).await.len(), 0);
    for sql in ["UPDATE audit SET actor = 'mallory'", "DELETE FROM audit"] {
        let e = execute(&db, sql).await;
        assert!(e.is_err(), "{sql} was allowed");
    }
    assert_eq!(page(AuditQuery::default()).await.len(), 2);
    s.close().await;
}
