-- What shards store of each step's point cloud: 'compact' (none; readers re-render them) or
-- 'full'. Everything written before the choice was full.
ALTER TABLE campaigns ADD COLUMN observations TEXT NOT NULL DEFAULT 'full';
ALTER TABLE shards ADD COLUMN observations TEXT NOT NULL DEFAULT 'full';
