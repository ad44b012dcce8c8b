//! The SQLite store: jobs and their event history, plus checkpoint and policy files written
//! atomically.
//!
//! A job's checkpoints are `jobs/<id>/checkpoints/step-<step, 12 digits>.safetensors`: the
//! step is in the name, so one is found by step without reading any file, the latest is the
//! highest, and `ls` sorts them. (Before retention a job had one, `jobs/<id>/checkpoint.safetensors`,
//! rewritten in place: it is still read, and moved under its step when its job next runs.)
//!
//! One `events` table holds every job's history in its own sequence (`job_id`, `seq`), so a
//! stream reads history in one ordered range scan; the `episodes` and `evaluations` views give
//! the same rows as columns for people inspecting the database with `sqlite3`. The database
//! runs in WAL mode with `synchronous=NORMAL`: a committed transaction survives the process
//! being killed (it is in the WAL file), which is the durability acknowledged metrics need.

use std::fs;
use std::io::{Seek, Write};
use std::path::{Path, PathBuf};
use std::sync::Mutex;

use rusqlite::{Connection, OptionalExtension, params};

use super::{Event, EventKind, JobError, JobRecord, JobState, ScoredStep};

const SCHEMA: &str = "
CREATE TABLE IF NOT EXISTS jobs (
    id INTEGER PRIMARY KEY,
    state TEXT NOT NULL,
    record TEXT NOT NULL
);
CREATE TABLE IF NOT EXISTS events (
    job_id INTEGER NOT NULL,
    seq INTEGER NOT NULL,
    kind TEXT NOT NULL,
    episode INTEGER,
    time_ms INTEGER NOT NULL,
    data TEXT NOT NULL,
    PRIMARY KEY (job_id, seq)
) WITHOUT ROWID;
CREATE VIEW IF NOT EXISTS episodes AS
    SELECT job_id, seq, episode,
        json_extract(data, '$.total_steps') AS total_steps,
        json_extract(data, '$.episode_return') AS episode_return,
        json_extract(data, '$.length') AS length,
        json_extract(data, '$.mean_100') AS mean_100,
        json_extract(data, '$.best_return') AS best_return,
        json_extract(data, '$.steps_per_sec') AS steps_per_sec,
        json_extract(data, '$.losses') AS losses
    FROM events WHERE kind = 'episode';
CREATE VIEW IF NOT EXISTS evaluations AS
    SELECT job_id, seq,
        json_extract(data, '$.total_steps') AS total_steps,
        json_extract(data, '$.episodes') AS episodes,
        json_extract(data, '$.mean_return') AS mean_return,
        json_extract(data, '$.std_return') AS std_return
    FROM events WHERE kind = 'evaluation';
";

/// Version of the schema above, in SQLite's `user_version`.
const SCHEMA_VERSION: i64 = 1;

/// The data directory: `dojo.sqlite` and `jobs/<id>/` files.
pub struct Store {
    dir: PathBuf,
    /// Held (locked) for the store's life, so two servers never share a data directory.
    _lock: fs::File,
    writer: Mutex<Connection>,
    readers: Mutex<Vec<Connection>>,
}

/// Reader connections kept open for reuse.
const READER_POOL: usize = 16;

fn open_connection(path: &Path) -> Result<Connection, JobError> {
    let conn = Connection::open(path)?;
    conn.busy_timeout(std::time::Duration::from_secs(10))?;
    conn.pragma_update(None, "journal_mode", "WAL")?;
    conn.pragma_update(None, "synchronous", "NORMAL")?;
    Ok(conn)
}

/// A connection for reads only (WAL mode is a property of the database file, set by the
/// writer's connection).
fn open_reader(path: &Path) -> Result<Connection, JobError> {
    let conn = Connection::open_with_flags(
        path,
        rusqlite::OpenFlags::SQLITE_OPEN_READ_ONLY | rusqlite::OpenFlags::SQLITE_OPEN_NO_MUTEX,
    )?;
    conn.busy_timeout(std::time::Duration::from_secs(10))?;
    Ok(conn)
}

fn corrupt(e: impl std::fmt::Display) -> JobError {
    JobError::Corrupt(e.to_string())
}

impl Store {
    /// Opens (creating if needed) the store in `dir`.
    pub fn open(dir: &Path) -> Result<Store, JobError> {
        fs::create_dir_all(dir.join("jobs")).map_err(|e| JobError::io(dir, e))?;
        let lock_path = dir.join("dojo.lock");
        let lock = fs::File::create(&lock_path).map_err(|e| JobError::io(&lock_path, e))?;
        match lock.try_lock() {
            Ok(()) => {}
            Err(fs::TryLockError::WouldBlock) => {
                return Err(JobError::FailedPrecondition(format!(
                    "{} is in use by another dojo serve",
                    dir.display()
                )));
            }
            Err(fs::TryLockError::Error(e)) => return Err(JobError::io(&lock_path, e)),
        }
        let conn = open_connection(&dir.join("dojo.sqlite"))?;
        let version: i64 = conn.pragma_query_value(None, "user_version", |r| r.get(0))?;
        if version > SCHEMA_VERSION {
            return Err(JobError::Corrupt(format!(
                "{} has schema version {version}; this dojo reads up to {SCHEMA_VERSION}",
                dir.display()
            )));
        }
        conn.execute_batch(SCHEMA)?;
        // Only a new database is written to here, so an existing one opens on a full disk.
        if version != SCHEMA_VERSION {
            conn.pragma_update(None, "user_version", SCHEMA_VERSION)?;
        }
        Ok(Store {
            dir: dir.to_owned(),
            _lock: lock,
            writer: Mutex::new(conn),
            readers: Mutex::new(Vec::new()),
        })
    }

    /// Whether the database takes a write now: commits a rewrite of the schema version with its
    /// own value, which appends a page to the write-ahead log and so needs space on disk.
    pub fn check_writable(&self) -> Result<(), JobError> {
        self.writer()
            .pragma_update(None, "user_version", SCHEMA_VERSION)?;
        Ok(())
    }

    /// The data directory.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// The directory of job `id`'s files.
    pub fn job_dir(&self, id: u64) -> PathBuf {
        self.dir.join("jobs").join(id.to_string())
    }

    /// The directory of job `id`'s checkpoints.
    pub fn checkpoint_dir(&self, id: u64) -> PathBuf {
        self.job_dir(id).join(CHECKPOINT_DIR)
    }

    /// Where job `id`'s checkpoint of step `step` is (or would be) written.
    pub fn checkpoint_path(&self, id: u64, step: u64) -> PathBuf {
        self.checkpoint_dir(id).join(checkpoint_name(step))
    }

    /// Where job `id` keeps the checkpoint of another job it starts from (`init_from`).
    pub fn init_path(&self, id: u64) -> PathBuf {
        self.job_dir(id).join(INIT_CHECKPOINT)
    }

    /// Keeps `source` (another job's checkpoint, opened as `opened`) as job `id`'s starting
    /// point ([`Store::init_path`]): a hard link, so it costs no space and outlives the
    /// source's retention. Where the link cannot be made (a file system without links, or the
    /// source's retention removed the name since it was opened) the open file is copied: its
    /// contents outlive its name, so the checkpoint StartJob found is the one kept.
    pub fn keep_init_checkpoint(
        &self,
        id: u64,
        source: &Path,
        opened: &fs::File,
    ) -> Result<(), JobError> {
        let path = self.init_path(id);
        let dir = self.job_dir(id);
        fs::create_dir_all(&dir).map_err(|e| JobError::io(&dir, e))?;
        let _ = fs::remove_file(&path);
        if fs::hard_link(source, &path).is_err() {
            let mut reader = opened;
            reader
                .seek(std::io::SeekFrom::Start(0))
                .map_err(|e| JobError::io(source, e))?;
            return write_atomic_with(&path, |f| std::io::copy(&mut reader, f).map(|_| ()));
        }
        sync_dir(&dir)
    }

    /// Where a dojo before checkpoint retention kept job `id`'s one checkpoint.
    pub fn legacy_checkpoint_path(&self, id: u64) -> PathBuf {
        self.job_dir(id).join(LEGACY_CHECKPOINT)
    }

    /// Job `id`'s checkpoint files, oldest first. A checkpoint of an older dojo
    /// ([`Store::legacy_checkpoint_path`]) is listed at `legacy_step` (the job's recorded
    /// checkpoint step) when the job has no other; temporary files and names that are not a
    /// checkpoint's are left out.
    pub fn checkpoints(&self, id: u64, legacy_step: u64) -> Result<Vec<CheckpointFile>, JobError> {
        let dir = self.checkpoint_dir(id);
        let mut files = Vec::new();
        match fs::read_dir(&dir) {
            Ok(entries) => {
                for entry in entries {
                    let entry = entry.map_err(|e| JobError::io(&dir, e))?;
                    let name = entry.file_name();
                    let Some(step) = name.to_str().and_then(parse_checkpoint_name) else {
                        continue;
                    };
                    let path = entry.path();
                    // Removed meanwhile (by retention): not a checkpoint any more.
                    if let Some(file) = CheckpointFile::at(path, step)? {
                        files.push(file);
                    }
                }
            }
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
            Err(e) => return Err(JobError::io(&dir, e)),
        }
        if files.is_empty()
            && let Some(file) = CheckpointFile::at(self.legacy_checkpoint_path(id), legacy_step)?
        {
            files.push(file);
        }
        files.sort_by_key(|f| f.step);
        Ok(files)
    }

    /// Moves job `id`'s checkpoint of an older dojo to its place under `step` (the step the
    /// learner restored from it is at), so it is listed, kept and pruned as any other. A
    /// rename within the job's directory, then an fsync of both directories.
    pub fn adopt_legacy_checkpoint(&self, id: u64, step: u64) -> Result<(), JobError> {
        let from = self.legacy_checkpoint_path(id);
        let dir = self.checkpoint_dir(id);
        fs::create_dir_all(&dir).map_err(|e| JobError::io(&dir, e))?;
        let to = self.checkpoint_path(id, step);
        fs::rename(&from, &to).map_err(|e| JobError::io(&from, e))?;
        sync_dir(&dir)?;
        sync_dir(&self.job_dir(id))
    }

    /// Deletes job `id`'s checkpoint of `file` (already gone counts as done).
    pub fn remove_checkpoint(&self, file: &CheckpointFile) -> Result<(), JobError> {
        match fs::remove_file(&file.path) {
            Ok(()) => Ok(()),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(()),
            Err(e) => Err(JobError::io(&file.path, e)),
        }
    }

    fn writer(&self) -> std::sync::MutexGuard<'_, Connection> {
        // A panic while holding the lock leaves the connection usable: SQLite rolls back.
        self.writer.lock().unwrap_or_else(|p| p.into_inner())
    }

    fn with_reader<T>(
        &self,
        f: impl FnOnce(&Connection) -> Result<T, JobError>,
    ) -> Result<T, JobError> {
        let pooled = self.readers.lock().unwrap_or_else(|p| p.into_inner()).pop();
        let conn = match pooled {
            Some(c) => c,
            None => open_reader(&self.dir.join("dojo.sqlite"))?,
        };
        let out = f(&conn);
        let mut pool = self.readers.lock().unwrap_or_else(|p| p.into_inner());
        if pool.len() < READER_POOL {
            pool.push(conn);
        }
        out
    }

    /// Inserts a new job with the first event of its history, in one transaction, and returns
    /// its id (also set in `record`).
    pub fn insert_job(&self, record: &mut JobRecord, first: &Event) -> Result<u64, JobError> {
        let conn = self.writer();
        let tx = conn.unchecked_transaction()?;
        let next: u64 = tx.query_row("SELECT COALESCE(MAX(id), 0) + 1 FROM jobs", [], |r| {
            r.get::<_, i64>(0)
        })? as u64;
        record.id = next;
        let json = serde_json::to_string(record).map_err(corrupt)?;
        tx.execute(
            "INSERT INTO jobs (id, state, record) VALUES (?1, ?2, ?3)",
            params![next as i64, record.state.name(), json],
        )?;
        insert_event(&tx, next, first)?;
        tx.commit()?;
        Ok(next)
    }

    /// Appends `event` to job `record.id`'s history and saves `record`, in one transaction.
    pub fn append(&self, record: &JobRecord, event: &Event) -> Result<(), JobError> {
        let json = serde_json::to_string(record).map_err(corrupt)?;
        let conn = self.writer();
        let tx = conn.unchecked_transaction()?;
        insert_event(&tx, record.id, event)?;
        tx.execute(
            "UPDATE jobs SET state = ?2, record = ?3 WHERE id = ?1",
            params![record.id as i64, record.state.name(), json],
        )?;
        tx.commit()?;
        Ok(())
    }

    /// Saves job `record.id`'s record, with no event.
    pub fn save_record(&self, record: &JobRecord) -> Result<(), JobError> {
        let json = serde_json::to_string(record).map_err(corrupt)?;
        self.writer().execute(
            "UPDATE jobs SET state = ?2, record = ?3 WHERE id = ?1",
            params![record.id as i64, record.state.name(), json],
        )?;
        Ok(())
    }

    /// Every job, in id order, with the last sequence number of its history.
    pub fn load_jobs(&self) -> Result<Vec<(JobRecord, u64)>, JobError> {
        self.with_reader(|conn| {
            let mut stmt = conn.prepare(
                "SELECT j.record, (SELECT COALESCE(MAX(seq), 0) FROM events e WHERE e.job_id = j.id)
                 FROM jobs j ORDER BY j.id",
            )?;
            let rows = stmt.query_map([], |r| Ok((r.get::<_, String>(0)?, r.get::<_, i64>(1)?)))?;
            let mut out = Vec::new();
            for row in rows {
                let (json, seq) = row?;
                let record: JobRecord = serde_json::from_str(&json).map_err(corrupt)?;
                out.push((record, seq as u64));
            }
            Ok(out)
        })
    }

    /// Up to `limit` events of job `id` with a sequence number above `after`, in order.
    pub fn events_after(&self, id: u64, after: u64, limit: usize) -> Result<Vec<Event>, JobError> {
        self.with_reader(|conn| {
            let mut stmt = conn.prepare_cached(
                "SELECT seq, kind, time_ms, data FROM events
                 WHERE job_id = ?1 AND seq > ?2 ORDER BY seq LIMIT ?3",
            )?;
            let rows = stmt.query_map(params![id as i64, after as i64, limit as i64], |r| {
                Ok((
                    r.get::<_, i64>(0)?,
                    r.get::<_, String>(1)?,
                    r.get::<_, i64>(2)?,
                    r.get::<_, String>(3)?,
                ))
            })?;
            let mut out = Vec::new();
            for row in rows {
                let (seq, kind, time_ms, data) = row?;
                let kind = match kind.as_str() {
                    "episode" => EventKind::Episode(serde_json::from_str(&data).map_err(corrupt)?),
                    "evaluation" => {
                        EventKind::Evaluation(serde_json::from_str(&data).map_err(corrupt)?)
                    }
                    _ => serde_json::from_str(&data).map_err(corrupt)?,
                };
                out.push(Event {
                    seq: seq as u64,
                    time_ms,
                    kind,
                });
            }
            Ok(out)
        })
    }

    /// Job `id`'s recorded evaluations (step and mean return), in the order they ran. One
    /// scan of the job's events: called when a job starts and by ListCheckpoints, not per
    /// step.
    pub fn evaluations(&self, id: u64) -> Result<Vec<ScoredStep>, JobError> {
        self.with_reader(|conn| {
            let mut stmt = conn.prepare_cached(
                "SELECT json_extract(data, '$.total_steps'), json_extract(data, '$.mean_return')
                 FROM events WHERE job_id = ?1 AND kind = 'evaluation' ORDER BY seq",
            )?;
            let rows = stmt.query_map([id as i64], |r| {
                Ok((r.get::<_, i64>(0)?, r.get::<_, Option<f64>>(1)?))
            })?;
            let mut out = Vec::new();
            for row in rows {
                // JSON has no NaN: serde writes a non-finite mean as null, which scores nothing.
                if let (step, Some(mean)) = row? {
                    out.push(ScoredStep {
                        step: step as u64,
                        mean,
                    });
                }
            }
            Ok(out)
        })
    }

    /// The state stored for job `id` (for tests and tools).
    pub fn stored_state(&self, id: u64) -> Result<Option<JobState>, JobError> {
        self.with_reader(|conn| {
            let s: Option<String> = conn
                .query_row("SELECT state FROM jobs WHERE id = ?1", [id as i64], |r| {
                    r.get(0)
                })
                .optional()?;
            Ok(s.and_then(|s| JobState::from_name(&s)))
        })
    }
}

/// Inserts one event row of job `id`.
fn insert_event(conn: &Connection, id: u64, event: &Event) -> Result<(), JobError> {
    let data = match &event.kind {
        EventKind::Episode(m) => serde_json::to_string(m),
        EventKind::Evaluation(m) => serde_json::to_string(m),
        other => serde_json::to_string(other),
    }
    .map_err(corrupt)?;
    let episode = match &event.kind {
        EventKind::Episode(m) => Some(m.episode as i64),
        _ => None,
    };
    conn.execute(
        "INSERT INTO events (job_id, seq, kind, episode, time_ms, data)
         VALUES (?1, ?2, ?3, ?4, ?5, ?6)",
        params![
            id as i64,
            event.seq as i64,
            event.kind.name(),
            episode,
            event.time_ms,
            data
        ],
    )?;
    Ok(())
}

/// The subdirectory of a job's directory holding its checkpoints.
const CHECKPOINT_DIR: &str = "checkpoints";
/// The one checkpoint file of a job written by a dojo before checkpoint retention.
const LEGACY_CHECKPOINT: &str = "checkpoint.safetensors";
/// The checkpoint of another job that a job starts from (`init_from`), in its directory.
const INIT_CHECKPOINT: &str = "init.safetensors";

/// The file name of the checkpoint of step `step`: zero-padded to 12 digits (budgets reach
/// 10^10 steps), so names sort by step.
fn checkpoint_name(step: u64) -> String {
    format!("step-{step:012}.safetensors")
}

/// The step of a checkpoint file name, if it is one ([`checkpoint_name`]).
fn parse_checkpoint_name(name: &str) -> Option<u64> {
    let digits = name.strip_prefix("step-")?.strip_suffix(".safetensors")?;
    if digits.is_empty() || !digits.bytes().all(|b| b.is_ascii_digit()) {
        return None;
    }
    digits.parse().ok()
}

/// A checkpoint file of a job.
#[derive(Debug, Clone, PartialEq)]
pub struct CheckpointFile {
    /// The environment step it holds.
    pub step: u64,
    /// Where it is.
    pub path: PathBuf,
    /// Its size.
    pub bytes: u64,
    /// When it was written (its modification time; 0 where the filesystem has none), ms
    /// since the Unix epoch.
    pub written_ms: i64,
}

impl CheckpointFile {
    /// The file at `path` holding step `step`, or `None` when there is none.
    fn at(path: PathBuf, step: u64) -> Result<Option<CheckpointFile>, JobError> {
        let meta = match fs::metadata(&path) {
            Ok(meta) => meta,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
            Err(e) => return Err(JobError::io(&path, e)),
        };
        let written_ms = meta
            .modified()
            .ok()
            .and_then(|t| t.duration_since(std::time::UNIX_EPOCH).ok())
            .map_or(0, |d| d.as_millis() as i64);
        Ok(Some(CheckpointFile {
            step,
            path,
            bytes: meta.len(),
            written_ms,
        }))
    }
}

/// Removes the temporary files [`write_atomic`] leaves in `dir` when the process dies during a
/// write: they are never read, and on a full disk their space is what others need.
pub fn remove_leftovers(dir: &Path) {
    let Ok(entries) = fs::read_dir(dir) else {
        return;
    };
    for entry in entries.flatten() {
        let path = entry.path();
        if path.extension().is_some_and(|e| e == TMP_EXTENSION) {
            let _ = fs::remove_file(path);
        }
    }
}

/// The extension of [`write_atomic`]'s temporary files.
const TMP_EXTENSION: &str = "tmp";

/// Writes `bytes` to `path` atomically: a temporary file beside it, fsync, rename, fsync of
/// the directory. A crash leaves either the old file or the new one, never a torn one.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), JobError> {
    write_atomic_with(path, |f| f.write_all(bytes))
}

/// [`write_atomic`] of what `write` puts into the temporary file.
fn write_atomic_with(
    path: &Path,
    write: impl FnOnce(&mut fs::File) -> std::io::Result<()>,
) -> Result<(), JobError> {
    let dir = path
        .parent()
        .ok_or_else(|| JobError::Corrupt(format!("{} has no parent", path.display())))?;
    fs::create_dir_all(dir).map_err(|e| JobError::io(dir, e))?;
    let tmp = path.with_extension(TMP_EXTENSION);
    let written = fs::File::create(&tmp)
        .and_then(|mut f| {
            write(&mut f)?;
            f.sync_all()
        })
        .and_then(|()| fs::rename(&tmp, path));
    if let Err(e) = written {
        // A torn temporary file only takes space (on a full disk, the space others need).
        let _ = fs::remove_file(&tmp);
        return Err(JobError::io(path, e));
    }
    sync_dir(dir)
}

/// Makes the entries of `dir` (a rename, a new file) durable.
fn sync_dir(dir: &Path) -> Result<(), JobError> {
    fs::File::open(dir)
        .and_then(|d| d.sync_all())
        .map_err(|e| JobError::io(dir, e))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn checkpoint_names_hold_their_step_and_sort_by_it() {
        assert_eq!(checkpoint_name(4000), "step-000000004000.safetensors");
        for step in [0, 1, 4000, 10_000_000_000, u64::MAX] {
            assert_eq!(parse_checkpoint_name(&checkpoint_name(step)), Some(step));
        }
        assert!(checkpoint_name(999) < checkpoint_name(1000));
        for other in [
            "step-000000004000.tmp",
            "step-.safetensors",
            "step-+4.safetensors",
            "checkpoint.safetensors",
            "best.policy",
        ] {
            assert_eq!(parse_checkpoint_name(other), None, "{other}");
        }
    }

    #[test]
    fn a_job_lists_its_checkpoints_by_step_and_an_older_dojos_file_when_it_has_no_other() {
        let dir = tempfile::tempdir().expect("tempdir");
        let store = Store::open(dir.path()).expect("open");
        assert_eq!(store.checkpoints(1, 0).expect("none"), []);
        write_atomic(&store.legacy_checkpoint_path(1), b"old").expect("legacy");
        let legacy = store.checkpoints(1, 300).expect("legacy");
        assert_eq!((legacy.len(), legacy[0].step, legacy[0].bytes), (1, 300, 3));
        store.adopt_legacy_checkpoint(1, 300).expect("adopt");
        assert!(!store.legacy_checkpoint_path(1).exists());
        for step in [1000, 200] {
            write_atomic(&store.checkpoint_path(1, step), b"state").expect("write");
        }
        fs::write(
            store.checkpoint_dir(1).join("step-000000009000.tmp"),
            b"torn",
        )
        .expect("tmp");
        let steps: Vec<u64> = store
            .checkpoints(1, 0)
            .expect("list")
            .iter()
            .map(|f| f.step)
            .collect();
        assert_eq!(steps, [200, 300, 1000]);
        let files = store.checkpoints(1, 0).expect("list");
        store.remove_checkpoint(&files[0]).expect("remove");
        store
            .remove_checkpoint(&files[0])
            .expect("removing twice is done");
        assert_eq!(store.checkpoints(1, 0).expect("list").len(), 2);
    }

    #[test]
    fn a_starting_checkpoint_is_kept_even_when_its_source_is_removed_after_it_was_found() {
        let dir = tempfile::tempdir().expect("tempdir");
        let store = Store::open(dir.path()).expect("open");
        let source = store.checkpoint_path(1, 4);
        write_atomic(&source, b"the source's weights").expect("source");
        // StartJob opens the checkpoint it found; the source's retention may then remove it
        // before the new job's link is made.
        let opened = fs::File::open(&source).expect("open source");
        store
            .remove_checkpoint(&store.checkpoints(1, 0).expect("list")[0])
            .expect("retention");
        assert!(!source.exists());
        store
            .keep_init_checkpoint(2, &source, &opened)
            .expect("kept from the open file");
        assert_eq!(
            fs::read(store.init_path(2)).expect("kept"),
            b"the source's weights"
        );
        // With the source in place it is a link to the same bytes.
        write_atomic(&store.checkpoint_path(1, 8), b"later weights").expect("source");
        let opened = fs::File::open(store.checkpoint_path(1, 8)).expect("open source");
        store
            .keep_init_checkpoint(3, &store.checkpoint_path(1, 8), &opened)
            .expect("linked");
        assert_eq!(
            fs::read(store.init_path(3)).expect("kept"),
            b"later weights"
        );
    }
}
