-- The coordinator's lease book. Units exist as rows only once first leased: a campaign of
-- millions of seeds costs one row until work starts, and `next_unit` says how far it got.

ALTER TABLE campaigns ADD COLUMN next_unit INTEGER NOT NULL DEFAULT 0;
ALTER TABLE campaigns ADD COLUMN lease_expiries INTEGER NOT NULL DEFAULT 0;
ALTER TABLE campaigns ADD COLUMN started_ms INTEGER;

CREATE TABLE units (
    campaign_id INTEGER NOT NULL REFERENCES campaigns (id),
    unit INTEGER NOT NULL,
    -- pending, leased, done, parked
    state TEXT NOT NULL,
    attempts INTEGER NOT NULL DEFAULT 0,
    lease_id TEXT,
    deadline_ms INTEGER,
    last_error TEXT,
    shard_id INTEGER REFERENCES shards (id),
    done_ms INTEGER,
    PRIMARY KEY (campaign_id, unit)
);
CREATE INDEX units_by_state ON units (state, campaign_id, unit);
CREATE INDEX units_by_done ON units (done_ms) WHERE done_ms IS NOT NULL;

-- Every lease ever given, so that a late completion can be traced to its unit (fencing).
CREATE TABLE leases (
    id TEXT PRIMARY KEY,
    campaign_id INTEGER NOT NULL REFERENCES campaigns (id),
    unit INTEGER NOT NULL,
    worker TEXT NOT NULL,
    issued_ms INTEGER NOT NULL
);

CREATE TABLE workers (
    id TEXT PRIMARY KEY,
    hostname TEXT NOT NULL,
    threads INTEGER NOT NULL,
    version TEXT NOT NULL,
    registered_ms INTEGER NOT NULL
);
