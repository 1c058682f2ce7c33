//! The lease book against a real SQLite file: what it wrote behind its ledger is what a
//! restarted coordinator finds.

use std::path::Path;

use h2r_coordinator::book::{Book, Completion};
use h2r_storage::campaign::CampaignSpec;
use h2r_storage::index::Index;
use h2r_storage::record::Episode;
use h2r_storage::shard::{ShardMeta, ShardWriter};

fn spec() -> CampaignSpec {
    CampaignSpec {
        name: "c".into(),
        preset: "t0".into(),
        planner: "idle".into(),
        planner_params: "{}".into(),
        seed_start: 10,
        seed_end: 16,
        unit_size: 2,
    }
}

/// A shard of step-less episodes for `seeds`, written at `path`; its checksum.
fn shard(path: &Path, seeds: std::ops::Range<u64>) -> String {
    let mut w = ShardWriter::create(path, ShardMeta::default(), &Default::default()).unwrap();
    for seed in seeds {
        w.append(&Episode::stepless(seed, "c", "idle")).unwrap();
    }
    w.finish().unwrap().sha256
}

async fn open(data: &Path) -> Book {
    Book::open(Index::open_for_service(data).await.unwrap(), 60_000).await.unwrap()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_reopened_book_has_every_change_the_first_one_made() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    let book = open(&data).await;
    assert!(book.create_campaign(&spec()).await.unwrap());
    let (leases, drained) = book.acquire("w", 3).await.unwrap();
    assert_eq!(leases.iter().map(|l| l.unit).collect::<Vec<_>>(), [0, 1, 2]);
    assert!(!drained);
    // Unit 0 is completed; unit 1 fails on every attempt and is parked; unit 2 stays leased.
    let file = dir.path().join("u0.mcap");
    let sha = shard(&file, 10..12);
    let r = book.complete(&leases[0].lease_id, &file, &sha).await.unwrap();
    assert_eq!(r, Completion::Accepted { shard: "shards/c/unit-00000000.mcap".into() });
    let mut lease = leases[1].lease_id.clone();
    for attempt in 1..=3 {
        assert_eq!(book.fail(&lease, "boom").await.unwrap(), attempt == 3);
        if attempt < 3 {
            let (again, _) = book.acquire("w", 1).await.unwrap();
            assert_eq!((again[0].unit, again[0].attempt), (1, attempt + 1));
            lease = again[0].lease_id.clone();
        }
    }
    let before = book.status(None).await.unwrap();
    book.flush().await.unwrap();
    drop(book);

    let book = open(&data).await;
    let after = book.status(None).await.unwrap();
    assert_eq!(after.len(), 1);
    let (b, a) = (&before[0], &after[0]);
    assert_eq!((a.units.done, a.units.parked, a.units.leased, a.units.pending), (1, 1, 1, 0));
    assert_eq!(
        (a.seeds.done, a.seeds.parked, a.seeds.leased),
        (b.seeds.done, b.seeds.parked, b.seeds.leased)
    );
    assert_eq!(a.parked[0].error, "boom");
    assert_eq!(a.parked[0].attempts, 3);
    // The lease from before the restart is live, and its completion is taken.
    assert!(book.heartbeat(&leases[2].lease_id).await.unwrap().is_some());
    let file = dir.path().join("u2.mcap");
    let sha = shard(&file, 14..16);
    assert!(matches!(
        book.complete(&leases[2].lease_id, &file, &sha).await.unwrap(),
        Completion::Accepted { .. }
    ));
    // A late completion of unit 0's lease is a duplicate; nothing is left to lease.
    let file = dir.path().join("u0b.mcap");
    let sha = shard(&file, 10..12);
    assert_eq!(book.complete(&leases[0].lease_id, &file, &sha).await.unwrap(), Completion::Duplicate);
    let (none, drained) = book.acquire("w", 4).await.unwrap();
    assert!(none.is_empty() && drained, "done, done, parked: the campaign is finished");
    let episodes: i64 =
        sqlx::query_scalar("SELECT COUNT(*) FROM episodes").fetch_one(book.index.pool()).await.unwrap();
    assert_eq!(episodes, 4);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn leases_written_behind_reach_the_database_before_it_closes() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    let book = open(&data).await;
    book.create_campaign(&spec()).await.unwrap();
    let (leases, _) = book.acquire("w", 2).await.unwrap();
    book.flush().await.unwrap();
    let rows: Vec<(String, String)> = sqlx::query_as("SELECT lease_id, state FROM units ORDER BY unit")
        .fetch_all(book.index.pool())
        .await
        .unwrap();
    assert_eq!(rows, leases.iter().map(|l| (l.lease_id.clone(), "leased".to_string())).collect::<Vec<_>>());
    let next: i64 =
        sqlx::query_scalar("SELECT next_unit FROM campaigns").fetch_one(book.index.pool()).await.unwrap();
    assert_eq!(next, 2);
}
