-- The dataset index: campaigns, their shards, and every episode in them.
-- Paths are relative to the data directory; times are seconds; log times are nanoseconds.

CREATE TABLE campaigns (
    id INTEGER PRIMARY KEY,
    name TEXT NOT NULL UNIQUE,
    preset TEXT NOT NULL,
    planner TEXT NOT NULL,
    planner_params TEXT NOT NULL DEFAULT '{}',
    seed_start INTEGER NOT NULL,
    seed_end INTEGER NOT NULL,
    unit_size INTEGER NOT NULL,
    -- active, cancelled
    state TEXT NOT NULL DEFAULT 'active',
    created_at INTEGER NOT NULL
);

CREATE TABLE shards (
    id INTEGER PRIMARY KEY,
    campaign_id INTEGER NOT NULL REFERENCES campaigns (id),
    path TEXT NOT NULL UNIQUE,
    bytes INTEGER NOT NULL,
    sha256 TEXT NOT NULL,
    episodes INTEGER NOT NULL,
    log_start INTEGER NOT NULL,
    log_end INTEGER NOT NULL,
    created_at INTEGER NOT NULL
);

CREATE TABLE episodes (
    id INTEGER PRIMARY KEY,
    campaign_id INTEGER NOT NULL REFERENCES campaigns (id),
    shard_id INTEGER NOT NULL REFERENCES shards (id),
    seed INTEGER NOT NULL,
    scene_id INTEGER NOT NULL,
    split TEXT NOT NULL,
    preset TEXT NOT NULL,
    object_family TEXT NOT NULL,
    object_index INTEGER NOT NULL,
    hand_side TEXT NOT NULL,
    planner TEXT NOT NULL,
    status TEXT NOT NULL,
    status_code INTEGER NOT NULL,
    -- Time to the outcome (for a success, the time to success).
    time_s REAL NOT NULL,
    steps INTEGER NOT NULL,
    log_start INTEGER NOT NULL,
    log_end INTEGER NOT NULL,
    wall_s REAL NOT NULL,
    -- Each seed of a campaign is indexed exactly once.
    UNIQUE (campaign_id, seed)
);

-- Few indexes, each earning its insertion cost (low-cardinality keys, so inserts append):
-- the trainer's query (campaign, split, status, planner), family filters, per-shard checks.
-- Filters without a usable prefix scan in row order and stop at the limit.
CREATE INDEX episodes_by_filter ON episodes (campaign_id, split, status, planner);
CREATE INDEX episodes_by_family ON episodes (object_family, status);
CREATE INDEX episodes_by_shard ON episodes (shard_id);

-- Episode counts and summed times per group and whole second of time, kept with every shard
-- insert, so that stats over millions of episodes read a few hundred rows.
CREATE TABLE episode_counts (
    campaign_id INTEGER NOT NULL REFERENCES campaigns (id),
    preset TEXT NOT NULL,
    planner TEXT NOT NULL,
    split TEXT NOT NULL,
    status TEXT NOT NULL,
    second INTEGER NOT NULL,
    n INTEGER NOT NULL,
    time_sum REAL NOT NULL,
    PRIMARY KEY (campaign_id, preset, planner, split, status, second)
);
CREATE INDEX shards_by_campaign ON shards (campaign_id);
