//! The lease book in the database: loaded once at start, then written behind the ledger in
//! multi-row statements, so that a commit costs a handful of statements whatever its size.

use h2r_storage::campaign::CampaignSpec;
use h2r_storage::index::MAX_PARAMS;
use h2r_storage::record::Observations;
use sqlx::{QueryBuilder, Row, Sqlite, SqliteConnection};

use super::ledger::{Campaign, Dirty, Ledger, Unit, UnitState};

pub fn spec_of(r: &sqlx::sqlite::SqliteRow) -> CampaignSpec {
    CampaignSpec {
        name: r.get("name"),
        preset: r.get("preset"),
        planner: r.get("planner"),
        planner_params: r.get("planner_params"),
        seed_start: r.get::<i64, _>("seed_start") as u64,
        seed_end: r.get::<i64, _>("seed_end") as u64,
        unit_size: r.get::<i64, _>("unit_size") as u64,
        observations: Observations::parse(r.get("observations")).unwrap_or_else(Observations::legacy),
    }
}

/// The campaign columns that [`spec_of`] reads, as a literal for `concat!`.
macro_rules! campaign_columns {
    () => {
        "id, name, preset, planner, planner_params, seed_start, seed_end, unit_size, observations, state, \
         next_unit, started_ms, lease_expiries"
    };
}

pub fn campaign_of(r: &sqlx::sqlite::SqliteRow) -> Campaign {
    let mut c = Campaign::new(r.get("id"), spec_of(r), r.get::<String, _>("state") == "active");
    c.next_unit = r.get::<i64, _>("next_unit") as u64;
    c.started_ms = r.get("started_ms");
    c.lease_expiries = r.get::<i64, _>("lease_expiries") as u64;
    c
}

/// The whole book as the database has it. Live leases get a full term from `now`: their
/// workers may still be at work, and heartbeats are not written.
pub async fn load(pool: &sqlx::SqlitePool, now: i64, lease_ms: i64) -> sqlx::Result<Ledger> {
    let mut ledger = Ledger::new(now);
    for r in sqlx::query(concat!("SELECT ", campaign_columns!(), " FROM campaigns")).fetch_all(pool).await? {
        let c = campaign_of(&r);
        ledger.campaigns.insert(c.id, c);
    }
    ledger.workers = sqlx::query_scalar::<_, String>("SELECT id FROM workers")
        .fetch_all(pool)
        .await?
        .into_iter()
        .collect();
    let rows = sqlx::query("SELECT campaign_id, unit, state, attempts, lease_id, last_error FROM units")
        .fetch_all(pool)
        .await?;
    for r in rows {
        let (cid, n): (i64, u64) = (r.get(0), r.get::<i64, _>(1) as u64);
        let Some(c) = ledger.campaigns.get_mut(&cid) else { continue };
        let state: String = r.get(2);
        let lease: Option<String> = r.get(4);
        let state = match (state.as_str(), lease) {
            ("done", _) => {
                c.done.set(n);
                c.done_units += 1;
                continue;
            }
            ("leased", Some(lease_id)) => {
                ledger.leases.insert(lease_id.clone(), (cid, n));
                UnitState::Leased { lease_id, deadline_ms: now + lease_ms }
            }
            ("parked", _) => UnitState::Parked,
            _ => {
                c.queue.insert(n);
                UnitState::Pending
            }
        };
        c.units.insert(n, Unit { state, attempts: r.get::<i64, _>(3) as u32, last_error: r.get(5) });
    }
    Ok(ledger)
}

/// Writes what changed: new leases, units' states, campaigns' progress.
pub async fn write(conn: &mut SqliteConnection, d: &Dirty) -> sqlx::Result<()> {
    for chunk in d.leases.chunks(MAX_PARAMS / 5) {
        let mut q =
            QueryBuilder::<Sqlite>::new("INSERT INTO leases (id, campaign_id, unit, worker, issued_ms) ");
        q.push_values(chunk, |mut b, l| {
            b.push_bind(&l.id)
                .push_bind(l.campaign)
                .push_bind(l.unit as i64)
                .push_bind(&l.worker)
                .push_bind(l.issued_ms);
        });
        q.build().execute(&mut *conn).await?;
    }
    for chunk in d.units.chunks(MAX_PARAMS / 7) {
        let mut q = QueryBuilder::<Sqlite>::new(
            "INSERT INTO units (campaign_id, unit, state, attempts, lease_id, deadline_ms, last_error) ",
        );
        q.push_values(chunk, |mut b, (cid, n, u)| {
            let (lease, deadline) = match &u.state {
                UnitState::Leased { lease_id, deadline_ms } => (Some(lease_id.as_str()), Some(*deadline_ms)),
                _ => (None, None),
            };
            b.push_bind(*cid)
                .push_bind(*n as i64)
                .push_bind(u.state.name())
                .push_bind(i64::from(u.attempts))
                .push_bind(lease)
                .push_bind(deadline)
                .push_bind(u.last_error.as_deref());
        });
        q.push(
            " ON CONFLICT (campaign_id, unit) DO UPDATE SET state = excluded.state, attempts = excluded.attempts, \
             lease_id = excluded.lease_id, deadline_ms = excluded.deadline_ms, last_error = excluded.last_error",
        );
        q.build().execute(&mut *conn).await?;
    }
    for &(cid, next, started, expiries) in &d.campaigns {
        sqlx::query("UPDATE campaigns SET next_unit = ?, started_ms = ?, lease_expiries = ? WHERE id = ?")
            .bind(next as i64)
            .bind(started)
            .bind(expiries as i64)
            .bind(cid)
            .execute(&mut *conn)
            .await?;
    }
    Ok(())
}

/// Marks units done with their shards: (campaign, unit, the lease that completed it, shard
/// id). A done unit keeps that lease's id: it says which worker did it.
pub async fn write_done(
    conn: &mut SqliteConnection,
    done: &[(i64, u64, &str, i64)],
    now: i64,
) -> sqlx::Result<()> {
    for chunk in done.chunks(MAX_PARAMS / 6) {
        let mut q = QueryBuilder::<Sqlite>::new(
            "INSERT INTO units (campaign_id, unit, state, lease_id, shard_id, done_ms) ",
        );
        q.push_values(chunk, |mut b, &(cid, n, lease, shard)| {
            b.push_bind(cid)
                .push_bind(n as i64)
                .push_bind("done")
                .push_bind(lease)
                .push_bind(shard)
                .push_bind(now);
        });
        q.push(
            " ON CONFLICT (campaign_id, unit) DO UPDATE SET state = 'done', shard_id = excluded.shard_id, \
             done_ms = excluded.done_ms, lease_id = excluded.lease_id, deadline_ms = NULL",
        );
        q.build().execute(&mut *conn).await?;
    }
    Ok(())
}
