//! The lease book against a real SQLite file: what it wrote behind its ledger is what a
//! restarted coordinator finds.

use std::path::Path;

use h2r_coordinator::book::{Book, Completion};
use h2r_storage::campaign::CampaignSpec;
use h2r_storage::index::Index;
use h2r_storage::record::Episode;
use h2r_storage::shard::{ShardMeta, ShardWriter, UnitRange};

fn spec() -> CampaignSpec {
    CampaignSpec {
        name: "c".into(),
        preset: "t0".into(),
        planner: "idle".into(),
        planner_params: "{}".into(),
        seed_start: 10,
        seed_end: 16,
        unit_size: 2,
        observations: Default::default(),
    }
}

/// A worker's shard of unit `unit` of `spec` (step-less episodes), written at `path`; its
/// checksum.
fn shard_of(spec: &CampaignSpec, path: &Path, unit: u64) -> String {
    let seeds = spec.unit_seeds(unit);
    let meta = ShardMeta {
        campaign: spec.name.clone(),
        writer: "tests".into(),
        spec: Some(spec.clone()),
        unit: Some(UnitRange { index: unit, seed_start: seeds.start, seed_end: seeds.end }),
        observations: Default::default(),
    };
    let mut w = ShardWriter::create(path, meta, &Default::default()).unwrap();
    for seed in seeds {
        w.append(&Episode::stepless(seed, &spec.name, "idle")).unwrap();
    }
    w.finish().unwrap().sha256
}

fn shard(path: &Path, unit: u64) -> String {
    shard_of(&spec(), path, unit)
}

async fn open(data: &Path) -> Book {
    Book::open(Index::open_for_service(data).await.unwrap(), 60_000, None).await.unwrap()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_reopened_book_has_every_change_the_first_one_made() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    let book = open(&data).await;
    assert!(book.create_campaign(&spec()).await.unwrap());
    let w = book.register("host", 1, "test").await.unwrap();
    let (leases, drained) = book.acquire(&w, 3).await.unwrap();
    assert_eq!(leases.iter().map(|l| l.unit).collect::<Vec<_>>(), [0, 1, 2]);
    assert!(!drained);
    // Unit 0 is completed; unit 1 fails on every attempt and is parked; unit 2 stays leased.
    let file = dir.path().join("u0.mcap");
    let sha = shard(&file, 0);
    let r = book.complete(&leases[0].lease_id, &file, &sha).await.unwrap();
    assert_eq!(r, Completion::Accepted { shard: "shards/c/unit-00000000.mcap".into() });
    let mut lease = leases[1].lease_id.clone();
    for attempt in 1..=3 {
        assert_eq!(book.fail(&lease, "boom").await.unwrap(), attempt == 3);
        if attempt < 3 {
            let (again, _) = book.acquire(&w, 1).await.unwrap();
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
    let sha = shard(&file, 2);
    assert!(matches!(
        book.complete(&leases[2].lease_id, &file, &sha).await.unwrap(),
        Completion::Accepted { .. }
    ));
    // A late completion of unit 0's lease is a duplicate; nothing is left to lease.
    let file = dir.path().join("u0b.mcap");
    let sha = shard(&file, 0);
    assert_eq!(book.complete(&leases[0].lease_id, &file, &sha).await.unwrap(), Completion::Duplicate);
    let (none, drained) = book.acquire(&w, 4).await.unwrap();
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
    let w = book.register("host", 1, "test").await.unwrap();
    let (leases, _) = book.acquire(&w, 2).await.unwrap();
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

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn leases_go_only_to_registered_workers_and_a_finished_campaign_says_done() {
    let dir = tempfile::tempdir().unwrap();
    let book = open(&dir.path().join("data")).await;
    let mut one = spec();
    one.seed_end = 12;
    book.create_campaign(&one).await.unwrap();
    for name in [".", "..", ".x"] {
        let mut bad = spec();
        bad.name = name.into();
        let e = book.create_campaign(&bad).await.unwrap_err().to_string();
        assert!(e.contains("must start with a letter or a digit"), "{name}: {e}");
    }
    let mut unknown = spec();
    unknown.name = "u".into();
    unknown.planner = "landmark".into();
    unknown.planner_params = r#"{"no_such_knob": 1}"#.into();
    assert!(book.create_campaign(&unknown).await.unwrap_err().to_string().contains("no_such_knob"));
    unknown.planner_params = "{}".into();
    unknown.seed_end = 3_000_000;
    assert!(book.create_campaign(&unknown).await.unwrap_err().to_string().contains("scenes 0..2000000"));
    let e = book.acquire("w-never-registered", 1).await.unwrap_err().to_string();
    assert!(e.contains("not registered"), "{e}");
    let w = book.register("host", 1, "test").await.unwrap();
    let (leases, _) = book.acquire(&w, 1).await.unwrap();
    assert_eq!(book.status(None).await.unwrap()[0].state, "active");
    let file = dir.path().join("u0.mcap");
    let sha = shard_of(&one, &file, 0);
    book.complete(&leases[0].lease_id, &file, &sha).await.unwrap();
    assert_eq!(book.status(None).await.unwrap()[0].state, "done");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn intake_refuses_a_shard_of_another_spec_and_one_damaged_under_its_own_checksum() {
    let dir = tempfile::tempdir().unwrap();
    let book = open(&dir.path().join("data")).await;
    book.create_campaign(&spec()).await.unwrap();
    let w = book.register("host", 1, "test").await.unwrap();
    let (leases, _) = book.acquire(&w, 1).await.unwrap();
    let id = &leases[0].lease_id;
    // Made with other planner parameters: the seeds are right, the campaign is not.
    let mut other = spec();
    other.planner_params = r#"{"x":1}"#.into();
    let file = dir.path().join("other.mcap");
    let sha = shard_of(&other, &file, 0);
    let e = book.complete(id, &file, &sha).await.unwrap_err().to_string();
    assert!(e.contains("records campaign spec"), "{e}");
    // The whole campaign's spec, but recorded as another unit.
    let file = dir.path().join("unit1.mcap");
    let sha = shard(&file, 1);
    assert!(book.complete(id, &file, &sha).await.is_err());
    // A flipped byte inside a chunk, with a checksum computed over the damage.
    let file = dir.path().join("bad.mcap");
    shard(&file, 0);
    let reader = h2r_storage::shard::ShardReader::open(&file).unwrap();
    let c = reader.summary().chunk_indexes.last().unwrap().clone();
    drop(reader);
    let mut bytes = std::fs::read(&file).unwrap();
    bytes[(c.chunk_start_offset + c.chunk_length - 8) as usize] ^= 0xff;
    std::fs::write(&file, &bytes).unwrap();
    let sha = h2r_storage::index::file_sha256(&file).unwrap();
    let e = book.complete(id, &file, &sha).await.unwrap_err().to_string();
    assert!(e.contains("shard for lease"), "{e}");
    // The real one is taken.
    let file = dir.path().join("good.mcap");
    let sha = shard(&file, 0);
    assert!(matches!(book.complete(id, &file, &sha).await.unwrap(), Completion::Accepted { .. }));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn campaigns_are_listed_in_bounded_pages_and_deleted_only_when_safe() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    let book = open(&data).await;
    for i in 0..5 {
        let mut s = spec();
        s.name = format!("c{i}");
        book.create_campaign(&s).await.unwrap();
    }
    // Pages of two, then pages cut by size: every campaign once, in order.
    for (max, bytes) in [(2, usize::MAX), (100, 1)] {
        let (mut names, mut after) = (Vec::new(), 0);
        loop {
            let (page, next) = book.list(after, max, bytes).await.unwrap();
            assert!(!page.is_empty() && page.len() <= max);
            names.extend(page.into_iter().map(|(s, _)| s.name));
            match next {
                Some(n) => after = n,
                None => break,
            }
        }
        assert_eq!(names, ["c0", "c1", "c2", "c3", "c4"]);
    }
    let w = book.register("host", 1, "test").await.unwrap();
    let (leases, _) = book.acquire(&w, 1).await.unwrap();
    assert_eq!(leases[0].spec.name, "c0");
    let e = book.delete("c0", true).await.unwrap_err().to_string();
    assert!(e.contains("leased"), "{e}");
    let mut c0 = spec();
    c0.name = "c0".into();
    let file = dir.path().join("u.mcap");
    let sha = shard_of(&c0, &file, 0);
    book.complete(&leases[0].lease_id, &file, &sha).await.unwrap();
    let e = book.delete("c0", false).await.unwrap_err().to_string();
    assert!(e.contains("--purge"), "{e}");
    assert_eq!(book.delete("c0", true).await.unwrap(), (1, 2));
    assert!(!data.join("shards/c0/unit-00000000.mcap").exists());
    assert_eq!(book.delete("c1", false).await.unwrap(), (0, 0));
    let names: Vec<String> =
        book.list(0, 100, usize::MAX).await.unwrap().0.into_iter().map(|(s, _)| s.name).collect();
    assert_eq!(names, ["c2", "c3", "c4"]);
    let left: i64 =
        sqlx::query_scalar("SELECT COUNT(*) FROM episodes").fetch_one(book.index.pool()).await.unwrap();
    assert_eq!(left, 0);
    // The name is free again, and its late completion is refused.
    assert!(book.create_campaign(&c0).await.unwrap());
    assert!(book.complete(&leases[0].lease_id, &file, &sha).await.is_err());
    let v = book.index.verify().await.unwrap();
    assert!(v.problems.is_empty(), "{:?}", v.problems);
}
