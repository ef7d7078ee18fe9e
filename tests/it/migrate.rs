//! An operator's view of the schema: `migrate` shows what would change and changes nothing,
//! `serve --no-migrate` refuses a database with migrations pending, `migrate --apply` applies
//! them. Run as a user would, with the real binary, on both backends.

use std::process::Output;
use std::time::Duration;
use ugv_fdi::server::store::{Database, planned_migrations};

ugv_fdi::on_both_backends!(migrate_shows_before_it_changes_and_serve_can_refuse,);

async fn ugv_fdi(args: &[&str]) -> Output {
    let run = tokio::process::Command::new(env!("CARGO_BIN_EXE_ugv-fdi"))
        .args(args)
        .env_remove("UGV_FDI_DB")
        .kill_on_drop(true)
        .output();
    tokio::time::timeout(Duration::from_secs(60), run)
        .await
        .expect("the command ends")
        .unwrap()
}

fn stdout(o: &Output) -> String {
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    String::from_utf8_lossy(&o.stdout).into_owned()
}

async fn migrate_shows_before_it_changes_and_serve_can_refuse(db: Database) {
    let url = match &db {
        Database::Sqlite(path) => path.display().to_string(),
        Database::Postgres(url) => url.clone(),
    };
    let planned = planned_migrations(&db);
    assert!(!planned.is_empty());

    // Looking twice: the same answer, nothing applied.
    for _ in 0..2 {
        let text = stdout(&ugv_fdi(&["migrate", "--db", &url, "--sql"]).await);
        for m in &planned {
            assert!(
                text.lines()
                    .any(|l| l.contains(&m.description) && l.ends_with("pending")),
                "{text}"
            );
        }
        assert!(
            text.contains("CREATE TABLE alarms"),
            "the SQL is shown: {text}"
        );
    }
    if let Database::Sqlite(path) = &db {
        assert!(!path.exists(), "looking created the file");
    }

    let refused = ugv_fdi(&[
        "serve",
        "--no-migrate",
        "--db",
        &url,
        "--bind",
        "127.0.0.1:0",
    ])
    .await;
    assert!(!refused.status.success());
    let err = String::from_utf8_lossy(&refused.stderr);
    assert!(
        err.contains(&format!("{} migration(s) to apply", planned.len())),
        "{err}"
    );

    let text = stdout(&ugv_fdi(&["migrate", "--db", &url, "--apply"]).await);
    assert!(
        text.contains(&format!("applied {}", planned.len())),
        "{text}"
    );
    let text = stdout(&ugv_fdi(&["migrate", "--db", &url]).await);
    assert!(text.contains("up to date"), "{text}");
    assert_eq!(
        text.lines().filter(|l| l.ends_with("applied")).count(),
        planned.len(),
        "{text}"
    );
}
