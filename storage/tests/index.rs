//! The SQLite index: filtered queries, stats, verify catching damage, rebuild from shards.

mod common;

use std::fs;
use std::path::Path;

use h2r_storage::campaign::CampaignSpec;
use h2r_storage::index::{EpisodeRow, Filter, Index, rebuild};
use h2r_storage::record::Episode;
use h2r_storage::shard::{ShardInfo, ShardMeta, ShardOptions, ShardWriter};

fn spec() -> CampaignSpec {
    CampaignSpec {
        name: "c1".into(),
        preset: "t0".into(),
        planner: "scripted".into(),
        planner_params: "{}".into(),
        seed_start: 0,
        seed_end: 40,
        unit_size: 2,
        observations: Default::default(),
    }
}

async fn add(index: &Index, name: &str, eps: &[Episode]) -> ShardInfo {
    let path = index.data_dir().join("shards").join(name);
    let meta = ShardMeta {
        campaign: "c1".into(),
        writer: "tests".into(),
        spec: Some(spec()),
        unit: None,
        observations: Default::default(),
    };
    let mut w = ShardWriter::create(&path, meta, &ShardOptions::default()).unwrap();
    for e in eps {
        w.append(e).unwrap();
    }
    let info = w.finish().unwrap();
    let rows: Vec<EpisodeRow> = eps
        .iter()
        .zip(&info.episodes)
        .map(|(e, entry)| EpisodeRow::new(&e.info, &e.outcome, entry))
        .collect();
    let cid = index.ensure_campaign(&spec()).await.unwrap();
    index.add_shard(cid, &info, &rows).await.unwrap();
    info
}

fn seeds(rows: &[h2r_storage::index::IndexedEpisode]) -> Vec<i64> {
    rows.iter().map(|r| r.seed).collect()
}

#[tokio::test]
async fn queries_stats_verify_and_rebuild() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path();
    let eps: Vec<Episode> = [0, 9, 18, 27].into_iter().map(common::episode).collect();
    let index = Index::open(data).await.unwrap();
    let a = add(&index, "a.mcap", &eps[..2]).await;
    let b = add(&index, "b.mcap", &eps[2..]).await;

    // Filters against what the episodes are.
    let all = index.query(&Filter::default()).await.unwrap();
    assert_eq!(seeds(&all), vec![0, 9, 18, 27]);
    assert_eq!(all[0].shard, "shards/a.mcap");
    assert_eq!(all[3].campaign, "c1");
    let success: Vec<i64> =
        eps.iter().filter(|e| e.outcome.status == "success").map(|e| e.info.seed as i64).collect();
    let q = index.query(&Filter { status: Some("success".into()), ..Default::default() }).await.unwrap();
    assert_eq!(seeds(&q), success);
    let test: Vec<i64> = eps.iter().filter(|e| e.info.split == "test").map(|e| e.info.seed as i64).collect();
    let q = index.query(&Filter { split: Some("test".into()), ..Default::default() }).await.unwrap();
    assert_eq!(seeds(&q), test);
    let q = index
        .query(&Filter { limit: Some(3), campaign: Some("c1".into()), ..Default::default() })
        .await
        .unwrap();
    assert_eq!(q.len(), 3);
    assert!(
        index
            .query(&Filter { campaign: Some("nope".into()), ..Default::default() })
            .await
            .unwrap()
            .is_empty()
    );
    let t = eps[1].outcome.time_s;
    let q =
        index.query(&Filter { min_time: Some(t), max_time: Some(t), ..Default::default() }).await.unwrap();
    assert!(seeds(&q).contains(&9));

    let st = index.stats(&Filter::default()).await.unwrap();
    assert_eq!((st.episodes, st.shards, st.campaigns), (4, 2, 1));
    assert_eq!(st.outcomes.get("success").copied().unwrap_or(0) as usize, success.len());
    assert_eq!(st.groups[0].success_time_histogram.iter().sum::<u64>() as usize, success.len());
    // The kept counts and a pass over the episodes agree.
    let family = eps[0].info.object.as_ref().unwrap().family.clone();
    let n_family = eps.iter().filter(|e| e.info.object.as_ref().unwrap().family == family).count();
    let sf = index.stats(&Filter { family: Some(family), ..Default::default() }).await.unwrap();
    assert_eq!(sf.episodes as usize, n_family);
    let by_split = index.stats(&Filter { split: Some("train".into()), ..Default::default() }).await.unwrap();
    assert_eq!(by_split.episodes as usize, eps.iter().filter(|e| e.info.split == "train").count());
    let scan = index.stats(&Filter { min_time: Some(0.0), ..Default::default() }).await.unwrap();
    assert_eq!(scan.groups[0].success_time_histogram, st.groups[0].success_time_histogram);
    assert_eq!(scan.groups[0].mean_success_time_s, st.groups[0].mean_success_time_s);

    // Each seed of a campaign once: a second shard with the same seed is refused.
    let dup = index.data_dir().join("shards").join("dup.mcap");
    let mut w = ShardWriter::create(&dup, ShardMeta::default(), &ShardOptions::default()).unwrap();
    w.append(&eps[0]).unwrap();
    let dinfo = w.finish().unwrap();
    let row = EpisodeRow::new(&eps[0].info, &eps[0].outcome, &dinfo.episodes[0]);
    let cid = index.ensure_campaign(&spec()).await.unwrap();
    assert!(index.add_shard(cid, &dinfo, &[row]).await.is_err());
    fs::remove_file(&dup).unwrap();

    assert!(index.verify().await.unwrap().problems.is_empty());

    // Rebuild reproduces the same rows.
    let before = index.query(&Filter::default()).await.unwrap();
    index.close().await;
    let rep = rebuild(data).await.unwrap();
    assert_eq!((rep.shards, rep.episodes, rep.campaigns), (2, 4, 1), "{:?}", rep.skipped);
    let index = Index::open_existing(data).await.unwrap();
    assert_eq!(index.query(&Filter::default()).await.unwrap(), before);

    // Damage: one shard deleted, a byte flipped in the other.
    fs::remove_file(&a.path).unwrap();
    let mut bytes = fs::read(&b.path).unwrap();
    let mid = bytes.len() / 2;
    bytes[mid] ^= 1;
    fs::write(&b.path, &bytes).unwrap();
    let rep = index.verify().await.unwrap();
    let says =
        |shard: &str, what: &str| rep.problems.iter().any(|p| p.shard == shard && p.what.contains(what));
    assert!(says("shards/a.mcap", "missing"), "{:?}", rep.problems);
    assert!(says("shards/b.mcap", "checksum mismatch"), "{:?}", rep.problems);
    index.close().await;
}

#[tokio::test]
async fn a_directory_without_an_index_is_named() {
    let dir = tempfile::tempdir().unwrap();
    let err = Index::open_existing(Path::new(dir.path())).await.err().unwrap().to_string();
    assert!(err.contains(&dir.path().display().to_string()) && err.contains("index.sqlite"), "{err}");
}

#[tokio::test]
async fn rebuild_refuses_unsafe_campaign_names_and_verify_finds_strays_anywhere() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path();
    let index = Index::open(data).await.unwrap();
    add(&index, "good.mcap", &[Episode::stepless(0, "c1", "scripted")]).await;
    index.close().await;
    // A shard that says its campaign is "..": its files would land outside shards/NAME/.
    let mut dots = spec();
    dots.name = "..".into();
    let bad = data.join("shards").join("dots.mcap");
    let meta = ShardMeta {
        campaign: "..".into(),
        writer: "tests".into(),
        spec: Some(dots),
        unit: None,
        observations: Default::default(),
    };
    let mut w = ShardWriter::create(&bad, meta, &ShardOptions::default()).unwrap();
    w.append(&Episode::stepless(1, "..", "scripted")).unwrap();
    w.finish().unwrap();
    let rep = rebuild(data).await.unwrap();
    assert_eq!(rep.shards, 1);
    assert!(
        rep.skipped
            .iter()
            .any(|p| p.shard == "shards/dots.mcap" && p.what.contains("must start with a letter")),
        "{:?}",
        rep.skipped
    );
    fs::remove_file(&bad).unwrap();
    // A shard outside shards/ (where `..` once wrote) is reported; hidden ones are not.
    let index = Index::open_existing(data).await.unwrap();
    fs::copy(data.join("shards/good.mcap"), data.join("unit-00000000.mcap")).unwrap();
    fs::create_dir_all(data.join(".scratch")).unwrap();
    fs::copy(data.join("shards/good.mcap"), data.join(".scratch/s.mcap")).unwrap();
    let rep = index.verify().await.unwrap();
    assert_eq!(rep.problems.len(), 1, "{:?}", rep.problems);
    assert_eq!(rep.problems[0].shard, "unit-00000000.mcap");
    assert!(rep.problems[0].what.contains("not indexed"));
    index.close().await;
}
