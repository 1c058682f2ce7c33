//! The `meta/` directory: `info.json`, `tasks.parquet` and the episodes table.

use std::collections::BTreeMap;
use std::path::Path;
use std::sync::Arc;

use arrow_array::builder::{Float64Builder, Int64Builder, ListBuilder, StringBuilder};
use arrow_array::{ArrayRef, Float64Array, Int64Array, RecordBatch, StringArray};
use arrow_schema::{DataType, Field, Schema};
use h2r_storage::index::IndexedEpisode;
use serde::Serialize;

use super::features::Feature;
use super::files::{Location, Rolling};
use super::stats::Summary;
use super::{ExportError, Options, TASK};

/// One exported episode: its index row and where its frames went.
pub struct EpisodeRow {
    pub row: IndexedEpisode,
    pub length: i64,
    /// The dataset-wide index of its first frame.
    pub from: i64,
    pub data: Location,
    /// Its frames' statistics, feature by feature, as `meta/stats.json` gives the dataset's.
    pub stats: BTreeMap<&'static str, Summary>,
}

pub fn write_json<T: Serialize>(path: &Path, value: &T) -> Result<(), ExportError> {
    let io = |e| ExportError::Io { path: path.to_path_buf(), source: e };
    std::fs::create_dir_all(path.parent().expect("a meta directory")).map_err(io)?;
    let mut text = serde_json::to_string_pretty(value).expect("plain data serialises");
    text.push('\n');
    std::fs::write(path, text).map_err(io)
}

#[derive(Serialize)]
struct Info<'a> {
    codebase_version: &'static str,
    robot_type: &'static str,
    total_episodes: usize,
    total_frames: i64,
    total_tasks: usize,
    chunks_size: u32,
    data_files_size_in_mb: u64,
    video_files_size_in_mb: u64,
    fps: f64,
    /// Split name to `first:end` episode indices.
    splits: BTreeMap<String, String>,
    data_path: &'static str,
    video_path: Option<&'static str>,
    features: BTreeMap<&'static str, &'a Feature>,
}

/// `splits`: each split's range of episode indices (episodes are ordered by split).
pub fn write_info(
    out: &Path,
    features: &[Feature],
    (episodes, frames): (usize, i64),
    splits: &BTreeMap<String, (usize, usize)>,
    dt: f64,
    opts: &Options,
) -> Result<(), ExportError> {
    let info = Info {
        codebase_version: "v3.0",
        robot_type: "franka_panda",
        total_episodes: episodes,
        total_frames: frames,
        total_tasks: 1,
        chunks_size: opts.chunks_size,
        data_files_size_in_mb: opts.file_size_mb,
        video_files_size_in_mb: 200,
        fps: 1.0 / dt,
        splits: splits.iter().map(|(k, (a, b))| (k.clone(), format!("{a}:{b}"))).collect(),
        data_path: "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet",
        video_path: None,
        features: features.iter().map(|f| (f.name, f)).collect(),
    };
    write_json(&out.join("meta/info.json"), &info)
}

fn i64s(v: impl Iterator<Item = i64>) -> ArrayRef {
    Arc::new(Int64Array::from(v.collect::<Vec<_>>()))
}

fn strings<'a>(v: impl Iterator<Item = &'a str>) -> ArrayRef {
    Arc::new(StringArray::from(v.collect::<Vec<_>>()))
}

/// `meta/tasks.parquet` as LeRobot writes it with pandas: the task string is the frame's
/// index (named `task`), `task_index` its one column.
pub fn write_tasks(out: &Path) -> Result<(), ExportError> {
    let pandas = r#"{"index_columns": ["task"], "column_indexes": [{"name": null, "field_name": null, "pandas_type": "unicode", "numpy_type": "object", "metadata": {"encoding": "UTF-8"}}], "columns": [{"name": "task_index", "field_name": "task_index", "pandas_type": "int64", "numpy_type": "int64", "metadata": null}, {"name": "task", "field_name": "task", "pandas_type": "unicode", "numpy_type": "object", "metadata": null}], "creator": {"library": "h2r", "version": "1"}, "pandas_version": "2.2.0"}"#;
    let schema = Arc::new(
        Schema::new(vec![
            Field::new("task_index", DataType::Int64, false),
            Field::new("task", DataType::Utf8, false),
        ])
        .with_metadata([("pandas", pandas)]),
    );
    let batch =
        RecordBatch::try_new(schema.clone(), vec![i64s([0].into_iter()), strings([TASK].into_iter())])?;
    let path = out.join("meta/tasks.parquet");
    let f = std::fs::File::create(&path).map_err(|e| ExportError::Io { path: path.clone(), source: e })?;
    let mut w = parquet::arrow::ArrowWriter::try_new(f, schema, None)?;
    w.write(&batch)?;
    w.close()?;
    Ok(())
}

/// Episodes per record batch of the episodes table: rows are held until a batch is full.
const EPISODES_PER_BATCH: usize = 1_000;

/// `meta/episodes/`, written as episodes come: LeRobot's columns (index, tasks, length, where
/// its frames are and where this row is), then h2r's (seed, scene, campaign, split, planner,
/// object family, outcome, success time), then the `stats/FEATURE/STAT` lists.
pub struct EpisodesWriter {
    schema: Arc<Schema>,
    names: Vec<&'static str>,
    rolling: Rolling,
    pending: Vec<EpisodeRow>,
    written: i64,
}

impl EpisodesWriter {
    /// `names`: the features whose statistics every row carries.
    pub fn new(out: &Path, names: Vec<&'static str>, limit: u64, chunks_size: u32) -> EpisodesWriter {
        let int = |n: &str| Field::new(n, DataType::Int64, false);
        let text = |n: &str| Field::new(n, DataType::Utf8, false);
        let mut fields = vec![
            int("episode_index"),
            Field::new("tasks", DataType::List(Arc::new(Field::new("item", DataType::Utf8, true))), false),
            int("length"),
            int("data/chunk_index"),
            int("data/file_index"),
            int("dataset_from_index"),
            int("dataset_to_index"),
            int("meta/episodes/chunk_index"),
            int("meta/episodes/file_index"),
            int("seed"),
            int("scene_id"),
            text("campaign"),
            text("split"),
            text("planner"),
            text("object_family"),
            text("outcome"),
            Field::new("success_time_s", DataType::Float64, true),
        ];
        let list = |t: DataType| DataType::List(Arc::new(Field::new("item", t, true)));
        for name in &names {
            for stat in &Summary::KEYS[..4] {
                fields.push(Field::new(format!("stats/{name}/{stat}"), list(DataType::Float64), false));
            }
            fields.push(Field::new(format!("stats/{name}/count"), list(DataType::Int64), false));
            for stat in &Summary::KEYS[4..] {
                fields.push(Field::new(format!("stats/{name}/{stat}"), list(DataType::Float64), false));
            }
        }
        let schema = Arc::new(Schema::new(fields));
        let rolling =
            Rolling::new(&out.join("meta/episodes"), schema.clone(), limit, chunks_size, EPISODES_PER_BATCH);
        EpisodesWriter { schema, names, rolling, pending: Vec::with_capacity(EPISODES_PER_BATCH), written: 0 }
    }

    pub fn push(&mut self, row: EpisodeRow) -> Result<(), ExportError> {
        self.pending.push(row);
        if self.pending.len() == EPISODES_PER_BATCH {
            self.flush()?;
        }
        Ok(())
    }

    pub fn finish(mut self) -> Result<(), ExportError> {
        self.flush()?;
        self.rolling.close()
    }

    fn flush(&mut self) -> Result<(), ExportError> {
        if self.pending.is_empty() {
            return Ok(());
        }
        let part = std::mem::take(&mut self.pending);
        let at = self.rolling.next_location()?;
        let first = self.written;
        let mut tasks = ListBuilder::new(StringBuilder::new()).with_field(Arc::new(Field::new(
            "item",
            DataType::Utf8,
            true,
        )));
        for _ in &part {
            tasks.values().append_value(TASK);
            tasks.append(true);
        }
        let r = |f: fn(&EpisodeRow) -> i64| i64s(part.iter().map(f));
        let mut columns: Vec<ArrayRef> = vec![
            i64s(first..first + part.len() as i64),
            Arc::new(tasks.finish()),
            r(|e| e.length),
            r(|e| e.data.chunk as i64),
            r(|e| e.data.file as i64),
            r(|e| e.from),
            r(|e| e.from + e.length),
            i64s(part.iter().map(|_| at.chunk as i64)),
            i64s(part.iter().map(|_| at.file as i64)),
            r(|e| e.row.seed),
            r(|e| e.row.scene_id),
            strings(part.iter().map(|e| e.row.campaign.as_str())),
            strings(part.iter().map(|e| e.row.split.as_str())),
            strings(part.iter().map(|e| e.row.planner.as_str())),
            strings(part.iter().map(|e| e.row.object_family.as_str())),
            strings(part.iter().map(|e| e.row.status.as_str())),
            Arc::new(Float64Array::from(
                part.iter().map(|e| (e.row.status == "success").then_some(e.row.time_s)).collect::<Vec<_>>(),
            )),
        ];
        let floats = |name: &str, stat: &str| -> ArrayRef {
            let mut b = ListBuilder::new(Float64Builder::new());
            for e in &part {
                b.values().append_slice(e.stats[name].get(stat));
                b.append(true);
            }
            Arc::new(b.finish())
        };
        for name in &self.names {
            for stat in &Summary::KEYS[..4] {
                columns.push(floats(name, stat));
            }
            let mut b = ListBuilder::new(Int64Builder::new());
            for e in &part {
                b.values().append_value(e.stats[name].count[0] as i64);
                b.append(true);
            }
            columns.push(Arc::new(b.finish()));
            for stat in &Summary::KEYS[4..] {
                columns.push(floats(name, stat));
            }
        }
        let written = self.rolling.write(&RecordBatch::try_new(self.schema.clone(), columns)?)?;
        debug_assert_eq!(written, at);
        self.written += part.len() as i64;
        Ok(())
    }
}
