CREATE TABLE IF NOT EXISTS jobs (
  seq INTEGER PRIMARY KEY AUTOINCREMENT,
  id TEXT NOT NULL UNIQUE,
  owner TEXT NOT NULL,
  status TEXT NOT NULL,
  created_at REAL NOT NULL,
  started_at REAL,
  finished_at REAL,
  input_path TEXT NOT NULL,
  input_name TEXT NOT NULL,
  input_bytes INTEGER NOT NULL DEFAULT 0,
  uploaded INTEGER NOT NULL DEFAULT 1,
  video_id TEXT NOT NULL,
  options TEXT NOT NULL DEFAULT '{}',
  batch TEXT,
  idem_key TEXT,
  idem_hash TEXT,
  attempts INTEGER NOT NULL DEFAULT 0,
  max_attempts INTEGER NOT NULL,
  not_before REAL NOT NULL,
  lease_token TEXT,
  lease_expires REAL,
  worker_id TEXT,
  worker_host TEXT,
  worker_pid INTEGER,
  progress REAL NOT NULL DEFAULT 0,
  stage TEXT,
  error TEXT,
  chunks INTEGER NOT NULL DEFAULT 0,
  chunks_3d INTEGER NOT NULL DEFAULT 0,
  chunks_2d INTEGER NOT NULL DEFAULT 0,
  result_attempt INTEGER
);
CREATE UNIQUE INDEX IF NOT EXISTS jobs_idem ON jobs (owner, idem_key);
CREATE INDEX IF NOT EXISTS jobs_queue ON jobs (status, seq);
CREATE INDEX IF NOT EXISTS jobs_owner ON jobs (owner, seq);
CREATE INDEX IF NOT EXISTS jobs_batch ON jobs (batch);
CREATE TABLE IF NOT EXISTS job_events (
  seq INTEGER PRIMARY KEY AUTOINCREMENT,
  job_id TEXT NOT NULL,
  at REAL NOT NULL,
  attempt INTEGER,
  kind TEXT NOT NULL,
  detail TEXT
);
CREATE INDEX IF NOT EXISTS job_events_job ON job_events (job_id, seq);
CREATE TABLE IF NOT EXISTS counters (name TEXT PRIMARY KEY, value REAL NOT NULL);
CREATE TABLE IF NOT EXISTS api_tokens (hash TEXT PRIMARY KEY, owner TEXT NOT NULL, created_at REAL NOT NULL);
