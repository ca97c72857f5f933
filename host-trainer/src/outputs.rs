//! Where a command may write: outputs never destroy a user's file.
//!
//! Every folder the tool writes into gets a manifest, `.calib-manifest.json`, naming each file
//! it wrote there and the command that wrote it (`train`, `export`, ...). A command claims its
//! output first ([`OutputFolder::claim`] for a folder, [`OutputFolder::claim_file`] for one
//! file), and is refused, with the name of what is in the way:
//! - a folder that is not empty (or a file that exists), unless `--force`;
//! - even with `--force`, a file the manifest does not list (the user's own) or lists as
//!   another command's (`export --out RUN/model.bpk` would replace the run's model).
//!
//! With `--force` only the listed files of the same command are replaced; nothing else is
//! touched. A name is listed before its file is written, so a kill never leaves a tool's file
//! unlisted. Stray temporary files of whole-or-nothing writes (`.partial-*`, see
//! [`crate::files::write_atomic`]) older than a minute are the remains of a killed run and are
//! removed when a folder is claimed.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use crate::files::FileError;

/// The manifest's file name.
pub const MANIFEST: &str = ".calib-manifest.json";

/// Why an output was refused.
#[derive(Debug, thiserror::Error)]
pub enum OutputError {
    /// The folder holds files already.
    #[error(
        "{dir} is not empty (it holds {entry}): choose a new folder, or give --force to replace the files calib's {command} wrote there (nothing else is touched)"
    )]
    NotEmpty {
        /// The folder.
        dir: PathBuf,
        /// One of its entries.
        entry: String,
        /// The command.
        command: String,
    },
    /// The output file exists.
    #[error("{path} exists: choose another name, or give --force to replace it")]
    Exists {
        /// The file.
        path: PathBuf,
    },
    /// The file is in the way and is not this command's to replace.
    #[error(
        "{path} was not written by calib {command}{owner}: it is not replaced, even with --force; choose another output"
    )]
    NotOurs {
        /// The file.
        path: PathBuf,
        /// The command asking.
        command: String,
        /// Who wrote it, as a phrase (" but by calib train", or " (not listed in its folder's manifest)").
        owner: String,
    },
    /// Reading or writing the manifest.
    #[error(transparent)]
    File(#[from] FileError),
}

/// A folder a command writes into, with its manifest.
#[derive(Debug)]
pub struct OutputFolder {
    dir: PathBuf,
    command: String,
    files: BTreeMap<String, String>,
}

impl OutputFolder {
    /// Claims folder `dir` for `command`'s output: an existing one must be empty (its manifest
    /// and stray temporary files aside) unless `force`. Nothing is created until a file is
    /// listed, so a command refused later leaves no folder behind.
    pub fn claim(dir: &Path, command: &str, force: bool) -> Result<Self, OutputError> {
        let folder = Self::open(dir, command)?;
        if !force && let Some(entry) = folder.first_entry()? {
            return Err(OutputError::NotEmpty {
                dir: dir.to_path_buf(),
                entry,
                command: command.into(),
            });
        }
        Ok(folder)
    }

    /// Claims the single file `path` for `command` (its folder may hold anything else);
    /// returns the folder, with `path` listed.
    pub fn claim_file(path: &Path, command: &str, force: bool) -> Result<Self, OutputError> {
        let dir = match path.parent() {
            Some(p) if !p.as_os_str().is_empty() => p,
            _ => Path::new("."),
        };
        let mut folder = Self::open(dir, command)?;
        let name = path
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        if path.exists() && !force {
            return Err(OutputError::Exists {
                path: path.to_path_buf(),
            });
        }
        folder.file(&name)?;
        Ok(folder)
    }

    /// Lists `name` (a file or folder inside) as this command's and returns its path;
    /// refused when something of that name exists that this command did not write.
    pub fn file(&mut self, name: &str) -> Result<PathBuf, OutputError> {
        let path = self.dir.join(name);
        let exists = path.exists() || path.symlink_metadata().is_ok();
        if exists {
            match self.files.get(name) {
                Some(c) if *c == self.command => {}
                owner => {
                    return Err(OutputError::NotOurs {
                        path,
                        command: self.command.clone(),
                        owner: owner
                            .map_or(" (its folder's manifest does not list it)".into(), |c| {
                                format!(" but by calib {c}")
                            }),
                    });
                }
            }
        }
        if self.files.get(name) != Some(&self.command) {
            self.files.insert(name.into(), self.command.clone());
            self.save()?;
        }
        Ok(path)
    }

    /// Lists each of `names` ([`OutputFolder::file`]).
    pub fn files(&mut self, names: &[&str]) -> Result<(), OutputError> {
        for n in names {
            self.file(n)?;
        }
        Ok(())
    }

    fn open(dir: &Path, command: &str) -> Result<Self, OutputError> {
        let manifest = dir.join(MANIFEST);
        let files = match std::fs::read_to_string(&manifest) {
            Ok(text) => serde_json::from_str(&text).map_err(FileError::json(&manifest))?,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => BTreeMap::new(),
            Err(e) => return Err(FileError::io(&manifest)(e).into()),
        };
        remove_stale_partials(dir);
        Ok(OutputFolder {
            dir: dir.to_path_buf(),
            command: command.into(),
            files,
        })
    }

    /// Some entry of the folder other than the manifest and temporary files.
    fn first_entry(&self) -> Result<Option<String>, OutputError> {
        let entries = match std::fs::read_dir(&self.dir) {
            Ok(e) => e,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
            Err(e) => return Err(FileError::io(&self.dir)(e).into()),
        };
        for e in entries {
            let e = e.map_err(FileError::io(&self.dir))?;
            let name = e.file_name().to_string_lossy().into_owned();
            if name != MANIFEST && !name.starts_with(crate::files::PARTIAL_PREFIX) {
                return Ok(Some(name));
            }
        }
        Ok(None)
    }

    fn save(&self) -> Result<(), OutputError> {
        crate::files::create_dir_all(&self.dir)?;
        let path = self.dir.join(MANIFEST);
        let text = serde_json::to_string_pretty(&self.files).map_err(FileError::json(&path))?;
        crate::files::write_atomic(&path, |w| std::io::Write::write_all(w, text.as_bytes()))
            .map_err(FileError::io(&path))?;
        Ok(())
    }
}

/// Removes the temporary files of whole-or-nothing writes older than a minute in `dir`.
fn remove_stale_partials(dir: &Path) {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return;
    };
    let minute_ago = std::time::SystemTime::now() - std::time::Duration::from_secs(60);
    for e in entries.flatten() {
        let name = e.file_name().to_string_lossy().into_owned();
        let stale = e
            .metadata()
            .and_then(|m| m.modified())
            .is_ok_and(|t| t < minute_ago);
        if name.starts_with(crate::files::PARTIAL_PREFIX) && stale && e.path().is_file() {
            let _ = std::fs::remove_file(e.path());
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_folder_with_a_users_file_is_refused_and_force_replaces_only_the_tools_files() {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("run");
        // A new folder is claimed; the files are listed as the command's.
        let mut f = OutputFolder::claim(&out, "train", false).unwrap();
        f.files(&["run.json", "model.bpk"]).unwrap();
        std::fs::write(out.join("run.json"), "{}").unwrap();
        std::fs::write(out.join("notes.txt"), "mine").unwrap();
        // Not empty: refused without --force, naming what is there.
        let e = OutputFolder::claim(&out, "train", false)
            .unwrap_err()
            .to_string();
        assert!(e.contains("is not empty") && e.contains("--force"), "{e}");
        // With --force the command's own files may be replaced, a user's file may not.
        let mut f = OutputFolder::claim(&out, "train", true).unwrap();
        assert!(f.file("run.json").is_ok());
        let e = f.file("notes.txt").unwrap_err().to_string();
        assert!(
            e.contains("notes.txt") && e.contains("manifest does not list"),
            "{e}"
        );
        assert_eq!(
            std::fs::read_to_string(out.join("notes.txt")).unwrap(),
            "mine"
        );
        // Another command's file is not replaced either.
        let e = OutputFolder::claim_file(&out.join("run.json"), "export", true)
            .unwrap_err()
            .to_string();
        assert!(e.contains("but by calib train"), "{e}");
        // A single new file next to others is fine; an existing one needs --force.
        assert!(OutputFolder::claim_file(&out.join("x.blob"), "export", false).is_ok());
        std::fs::write(out.join("x.blob"), "b").unwrap();
        let e = OutputFolder::claim_file(&out.join("x.blob"), "export", false)
            .unwrap_err()
            .to_string();
        assert!(e.contains("exists") && e.contains("--force"), "{e}");
        assert!(OutputFolder::claim_file(&out.join("x.blob"), "export", true).is_ok());
        let e = OutputFolder::claim_file(&out.join("notes.txt"), "export", true)
            .unwrap_err()
            .to_string();
        assert!(e.contains("not written by calib export"), "{e}");
    }

    #[test]
    fn stale_temporary_files_are_removed_fresh_ones_kept() {
        let dir = tempfile::tempdir().unwrap();
        let old = dir.path().join(".partial-old");
        let new = dir.path().join(".partial-new");
        std::fs::write(&old, "x").unwrap();
        std::fs::write(&new, "x").unwrap();
        let t = std::time::SystemTime::now() - std::time::Duration::from_secs(3600);
        std::fs::File::options()
            .write(true)
            .open(&old)
            .unwrap()
            .set_modified(t)
            .unwrap();
        OutputFolder::claim(dir.path(), "simulate", false).unwrap();
        assert!(!old.exists() && new.exists());
    }
}
