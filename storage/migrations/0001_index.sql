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

-- The trainer's and the CLI's filters: campaign, split, status, planner, family, time.
CREATE INDEX episodes_by_filter ON episodes (campaign_id, split, status, planner);
CREATE INDEX episodes_by_status ON episodes (status, split, planner);
CREATE INDEX episodes_by_family ON episodes (object_family, status);
CREATE INDEX episodes_by_time ON episodes (time_s);
CREATE INDEX episodes_by_shard ON episodes (shard_id);
CREATE INDEX shards_by_campaign ON shards (campaign_id);
