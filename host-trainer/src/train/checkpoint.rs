//! Resumable training state that survives a kill at any instant.
//!
//! Training is a list of stages (phase 1; then phase 2 and 3 for every cell of the weight
//! grid). Every random draw of a step is derived from (seed, stage, step), so a run resumed
//! from a checkpoint reaches the same parameters as an uninterrupted one; the checkpoint only
//! has to be *consistent*.
//!
//! A checkpoint is a generation: a folder `checkpoint/gen-<n>/` with the state and every file
//! a resume reads (each finished stage's best model, the running stage's current model,
//! optimizer and best model). A generation is written completely under a temporary name
//! (`gen-<n>.partial`, every file synced), renamed, and then committed by the one small
//! pointer file `checkpoint/HEAD` (written to a temporary file, synced, renamed over the old
//! one, the folder synced). Until HEAD names the new generation the previous one stays as it
//! was, so a kill leaves HEAD naming a complete generation, old or new; the next [`open`]
//! removes what no HEAD names. Files a generation keeps from the previous one are hard links
//! (copies where the file system has none): nothing is copied twice.
//!
//! [`open`]: Checkpoint::open

use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

use crate::files::FileError;

/// Progress of a run, as saved in a generation's `state.json`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct State {
    /// Validation score of every finished stage, in stage order.
    pub finished: Vec<f64>,
    /// Validation score of every stage's starting point, in stage order.
    pub initial: Vec<f64>,
    /// Next step of the running stage.
    pub step: usize,
    /// Best validation score of the running stage so far.
    pub best_score: Option<f64>,
    /// Every validation fold's cross-fitted pick so far, over the final phase's stages.
    #[serde(default)]
    pub cross_fit: super::cross_fit::CrossFit,
}

/// The files of a generation besides its state.
pub mod names {
    /// Current model of the running stage.
    pub const CURRENT: &str = "current.bpk";
    /// Best model of the running stage.
    pub const BEST: &str = "best.bpk";
    /// Optimizer of the running stage.
    pub const OPTIMIZER: &str = "optimizer.bpk";

    /// Best model of finished stage `k`.
    pub fn stage(k: usize) -> String {
        format!("stage-{k}.bpk")
    }
}

/// The checkpoint's folder inside a run folder.
pub const DIR: &str = "checkpoint";
const STATE: &str = "state.json";
const HEAD: &str = "HEAD";
const GENERATION: &str = "gen-";
const PARTIAL: &str = ".partial";

/// Writes one file at the path it is given.
pub type Writer<'a> = Box<dyn FnOnce(&Path) -> Result<(), FileError> + 'a>;

/// What a new generation holds under one name.
pub enum Content<'a> {
    /// A file this closure writes at the path it is given.
    Write(Writer<'a>),
    /// The previous generation's file of this name.
    Keep,
    /// The previous generation's file of another name.
    From(String),
}

/// A committed generation.
#[derive(Clone, Debug)]
pub struct Generation {
    dir: PathBuf,
    number: u64,
    /// Its state.
    pub state: State,
}

impl Generation {
    /// The file `name` of this generation.
    pub fn path(&self, name: &str) -> PathBuf {
        self.dir.join(name)
    }
}

/// A run's `checkpoint/` folder.
#[derive(Clone, Debug)]
pub struct Checkpoint {
    dir: PathBuf,
}

impl Checkpoint {
    /// The checkpoint folder of `run`.
    pub fn of(run: &Path) -> Checkpoint {
        Checkpoint { dir: run.join(DIR) }
    }

    /// The folder.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// The committed generation, or None for a fresh run (no HEAD). Generations HEAD does not
    /// name (an uncommitted one a kill left, or one a later commit superseded) are removed.
    pub fn open(&self) -> Result<Option<Generation>, FileError> {
        let head = self.dir.join(HEAD);
        let committed = match std::fs::read_to_string(&head) {
            Ok(text) => Some(text.trim().to_string()),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => None,
            Err(e) => return Err(FileError::io(&head)(e)),
        };
        self.remove_generations_except(committed.as_deref())?;
        let Some(name) = committed else {
            return Ok(None);
        };
        let number = name
            .strip_prefix(GENERATION)
            .and_then(|n| n.parse().ok())
            .ok_or_else(|| FileError::Io {
                path: head.clone(),
                source: std::io::Error::other(format!(
                    "names \"{name}\", not a checkpoint generation: the checkpoint is damaged; \
                     start the run again in a new folder"
                )),
            })?;
        let dir = self.dir.join(&name);
        let state_path = dir.join(STATE);
        let text = std::fs::read_to_string(&state_path).map_err(FileError::io(&state_path))?;
        let state = serde_json::from_str(&text).map_err(FileError::json(&state_path))?;
        Ok(Some(Generation { dir, number, state }))
    }

    /// Writes a generation with `state` and `files` after `previous` and commits it; the
    /// previous generation is removed once the new one is committed.
    pub fn commit(
        &self,
        previous: Option<&Generation>,
        state: &State,
        files: Vec<(String, Content<'_>)>,
    ) -> Result<Generation, FileError> {
        crate::files::create_dir_all(&self.dir)?;
        let number = previous.map_or(0, |g| g.number + 1);
        let name = format!("{GENERATION}{number:06}");
        let partial = self.dir.join(format!("{name}{PARTIAL}"));
        if partial.exists() {
            failpoint::io(&partial, || std::fs::remove_dir_all(&partial))?;
        }
        failpoint::io(&partial, || std::fs::create_dir(&partial))?;
        for (file, content) in files {
            let dest = partial.join(&file);
            let from = match content {
                Content::Write(write) => {
                    failpoint::check(&dest)?;
                    write(&dest)?;
                    failpoint::io(&dest, || sync_file(&dest))?;
                    continue;
                }
                Content::Keep => file,
                Content::From(other) => other,
            };
            let prev = previous.ok_or_else(|| FileError::Io {
                path: dest.clone(),
                source: std::io::Error::other("no previous generation to keep a file from"),
            })?;
            let src = prev.path(&from);
            failpoint::io(&dest, || link_or_copy(&src, &dest))?;
        }
        let state_path = partial.join(STATE);
        let text = serde_json::to_string_pretty(state).map_err(FileError::json(&state_path))?;
        failpoint::io(&state_path, || std::fs::write(&state_path, &text))?;
        failpoint::io(&state_path, || sync_file(&state_path))?;
        let dir = self.dir.join(&name);
        failpoint::io(&dir, || std::fs::rename(&partial, &dir))?;
        failpoint::io(&self.dir, || sync_dir(&self.dir))?;
        // The commit point.
        let head = self.dir.join(HEAD);
        let head_tmp = self.dir.join(format!("{HEAD}{PARTIAL}"));
        failpoint::io(&head_tmp, || std::fs::write(&head_tmp, format!("{name}\n")))?;
        failpoint::io(&head_tmp, || sync_file(&head_tmp))?;
        failpoint::io(&head, || std::fs::rename(&head_tmp, &head))?;
        failpoint::io(&self.dir, || sync_dir(&self.dir))?;
        if let Some(prev) = previous {
            failpoint::io(&prev.dir, || std::fs::remove_dir_all(&prev.dir))?;
        }
        Ok(Generation {
            dir,
            number,
            state: state.clone(),
        })
    }

    /// Removes the checkpoint (HEAD and every generation), and the folder itself when nothing
    /// else is in it: a file someone else put there stays.
    pub fn remove(&self) -> Result<(), FileError> {
        if !self.dir.exists() {
            return Ok(());
        }
        self.remove_generations_except(None)?;
        for name in [HEAD.to_string(), format!("{HEAD}{PARTIAL}")] {
            let p = self.dir.join(name);
            if p.exists() {
                std::fs::remove_file(&p).map_err(FileError::io(&p))?;
            }
        }
        let empty = std::fs::read_dir(&self.dir)
            .map_err(FileError::io(&self.dir))?
            .next()
            .is_none();
        if empty {
            std::fs::remove_dir(&self.dir).map_err(FileError::io(&self.dir))?;
        }
        Ok(())
    }

    /// Removes every generation folder (committed or partial) but `keep`.
    fn remove_generations_except(&self, keep: Option<&str>) -> Result<(), FileError> {
        let entries = match std::fs::read_dir(&self.dir) {
            Ok(e) => e,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(()),
            Err(e) => return Err(FileError::io(&self.dir)(e)),
        };
        for entry in entries {
            let entry = entry.map_err(FileError::io(&self.dir))?;
            let name = entry.file_name().to_string_lossy().into_owned();
            let ours = name.starts_with(GENERATION)
                && name[GENERATION.len()..]
                    .trim_end_matches(PARTIAL)
                    .chars()
                    .all(|c| c.is_ascii_digit());
            if ours && Some(name.as_str()) != keep && entry.path().is_dir() {
                std::fs::remove_dir_all(entry.path()).map_err(FileError::io(entry.path()))?;
            }
        }
        Ok(())
    }
}

fn sync_file(path: &Path) -> std::io::Result<()> {
    std::fs::File::open(path)?.sync_all()
}

fn sync_dir(dir: &Path) -> std::io::Result<()> {
    // Directories can be opened and synced on Unix; elsewhere the rename is what there is.
    match std::fs::File::open(dir) {
        Ok(f) => f.sync_all().or(Ok(())),
        Err(_) => Ok(()),
    }
}

fn link_or_copy(src: &Path, dest: &Path) -> std::io::Result<()> {
    std::fs::hard_link(src, dest).or_else(|_| std::fs::copy(src, dest).map(|_| ()))
}

/// Saves a burn record to `path` through a temporary file, so a kill mid-write leaves the
/// previous file intact.
pub fn save_record(record: burn::store::ModuleRecord, path: &Path) -> Result<(), FileError> {
    let tmp = path.with_extension("bpk.partial");
    record.save(&tmp).map_err(FileError::record(&tmp))?;
    std::fs::rename(&tmp, path).map_err(FileError::io(path))
}

/// Failure injection for the crash-consistency test: every file operation of a commit is
/// counted on this thread, and the armed one fails as if the process had been killed just
/// before it (nothing after it runs: the caller returns the error). Only in test builds and
/// behind the `failpoints` feature (the workspace's tests turn it on); elsewhere the
/// operations run straight.
#[cfg(any(test, feature = "failpoints"))]
pub mod failpoint {
    use super::*;
    use std::cell::Cell;

    thread_local! {
        static COUNT: Cell<usize> = const { Cell::new(0) };
        static ARMED: Cell<Option<usize>> = const { Cell::new(None) };
    }

    /// Counts from zero again; the `n`-th operation from now (0-based) fails.
    pub fn arm(n: usize) {
        COUNT.with(|c| c.set(0));
        ARMED.with(|a| a.set(Some(n)));
    }

    /// No operation fails; counts from zero again.
    pub fn disarm() {
        COUNT.with(|c| c.set(0));
        ARMED.with(|a| a.set(None));
    }

    /// Operations counted since the last [`arm`] or [`disarm`].
    pub fn count() -> usize {
        COUNT.with(Cell::get)
    }

    /// One operation on `path`: fails when it is the armed one.
    pub(super) fn check(path: &Path) -> Result<(), FileError> {
        let n = COUNT.with(|c| {
            let n = c.get();
            c.set(n + 1);
            n
        });
        if ARMED.with(Cell::get) == Some(n) {
            return Err(FileError::Io {
                path: path.to_path_buf(),
                source: std::io::Error::other(format!("failpoint {n}: killed here")),
            });
        }
        Ok(())
    }

    /// [`check`], then `op`.
    pub(super) fn io(
        path: &Path,
        op: impl FnOnce() -> std::io::Result<()>,
    ) -> Result<(), FileError> {
        check(path)?;
        op().map_err(FileError::io(path))
    }
}

/// Without failure injection: every operation runs.
#[cfg(not(any(test, feature = "failpoints")))]
mod failpoint {
    use super::*;

    /// Nothing to check.
    pub(super) fn check(_: &Path) -> Result<(), FileError> {
        Ok(())
    }

    /// `op`.
    pub(super) fn io(
        path: &Path,
        op: impl FnOnce() -> std::io::Result<()>,
    ) -> Result<(), FileError> {
        op().map_err(FileError::io(path))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn write(text: &'static str) -> Content<'static> {
        Content::Write(Box::new(move |p: &Path| {
            std::fs::write(p, text).map_err(FileError::io(p))
        }))
    }

    #[test]
    fn a_commit_killed_at_any_operation_leaves_the_old_or_the_new_generation() {
        let dir = tempfile::tempdir().unwrap();
        let ck = Checkpoint::of(dir.path());
        let s1 = State {
            step: 1,
            ..State::default()
        };
        let s2 = State {
            step: 2,
            ..State::default()
        };
        let first = ck
            .commit(
                None,
                &s1,
                vec![("a".into(), write("one")), ("b".into(), write("bee"))],
            )
            .unwrap();
        // Count the second commit's operations, then kill it at each in turn.
        let second = |ck: &Checkpoint, prev: &Generation| {
            ck.commit(
                Some(prev),
                &s2,
                vec![
                    ("a".into(), write("two")),
                    ("b".into(), Content::Keep),
                    ("c".into(), Content::From("a".into())),
                ],
            )
        };
        let probe = tempfile::tempdir().unwrap();
        let pck = Checkpoint::of(probe.path());
        let p1 = pck
            .commit(
                None,
                &s1,
                vec![("a".into(), write("one")), ("b".into(), write("bee"))],
            )
            .unwrap();
        failpoint::disarm();
        second(&pck, &p1).unwrap();
        let ops = failpoint::count();
        assert!(ops >= 12, "{ops} operations");
        let mut first = first;
        for n in 0..ops {
            failpoint::arm(n);
            let killed = second(&ck, &first);
            failpoint::disarm();
            assert!(killed.is_err(), "operation {n} was not reached");
            let g = ck.open().unwrap().unwrap();
            let read = |name: &str| std::fs::read_to_string(g.path(name)).unwrap();
            match g.state.step {
                1 => assert_eq!((read("a"), read("b")), ("one".into(), "bee".into())),
                2 => assert_eq!(
                    (read("a"), read("b"), read("c")),
                    ("two".into(), "bee".into(), "one".into())
                ),
                s => panic!("step {s}"),
            }
            // Only the committed generation is left after open.
            let gens = std::fs::read_dir(ck.dir())
                .unwrap()
                .filter(|e| {
                    e.as_ref()
                        .unwrap()
                        .file_name()
                        .to_string_lossy()
                        .starts_with("gen-")
                })
                .count();
            assert_eq!(gens, 1, "after a kill at operation {n}");
            if g.state.step == 2 {
                // Back to a one-generation checkpoint at step 1 for the next kill.
                ck.remove().unwrap();
                first = ck
                    .commit(
                        None,
                        &s1,
                        vec![("a".into(), write("one")), ("b".into(), write("bee"))],
                    )
                    .unwrap();
            } else {
                first = g;
            }
        }
    }

    #[test]
    fn removing_the_checkpoint_keeps_a_file_someone_else_put_there() {
        let dir = tempfile::tempdir().unwrap();
        let ck = Checkpoint::of(dir.path());
        ck.commit(None, &State::default(), vec![("a".into(), write("x"))])
            .unwrap();
        std::fs::write(ck.dir().join("notes.txt"), "keep").unwrap();
        ck.remove().unwrap();
        assert_eq!(
            std::fs::read_to_string(ck.dir().join("notes.txt")).unwrap(),
            "keep"
        );
        assert!(!ck.dir().join("HEAD").exists());
        std::fs::remove_file(ck.dir().join("notes.txt")).unwrap();
        ck.commit(None, &State::default(), vec![]).unwrap();
        ck.remove().unwrap();
        assert!(!ck.dir().exists());
    }
}
