//! The optional API key (`--api-key`, `--api-key-file`): when set, every
//! call but the health probes needs `Authorization: Bearer KEY`, on HTTP as
//! in gRPC metadata.
//!
//! Keys are kept only as SHA-256 digests. A presented key is hashed and
//! compared with every digest in constant time (no early exit, and the
//! comparison's length is the digest's, not the key's), so timing tells an
//! attacker nothing about how much of a guess was right. A key is never
//! logged, and the server's logged configuration leaves it out.

use std::path::{Path, PathBuf};
use std::sync::RwLock;
use std::time::SystemTime;

use sha2::{Digest, Sha256};
use subtle::ConstantTimeEq;

use super::errors::ServiceError;

/// The shortest key accepted: a key is a password that is never typed, so
/// there is no reason for a guessable one.
pub const MIN_KEY_CHARS: usize = 16;

/// Who made a request, as far as the service can tell.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Caller {
    /// No key is required: every caller is the same to the service.
    Anyone,
    /// The holder of the key with this fingerprint (SHA-256, hex).
    Key(String),
}

impl Caller {
    /// The owner a job created by this caller records (`None`: anyone's).
    pub fn owner(&self) -> Option<String> {
        match self {
            Caller::Anyone => None,
            Caller::Key(fingerprint) => Some(fingerprint.clone()),
        }
    }

    /// Whether this caller may see a job owned by `owner`. A job made under
    /// a key is its holder's alone; one made when no key was required is
    /// anyone's, and without a key required now every job is anyone's (the
    /// service then behaves as if it had never had keys).
    pub fn may_see(&self, owner: Option<&str>) -> bool {
        match (self, owner) {
            (Caller::Key(mine), Some(theirs)) => {
                bool::from(mine.as_bytes().ct_eq(theirs.as_bytes()))
            }
            _ => true,
        }
    }
}

#[derive(Debug, thiserror::Error)]
pub enum KeyError {
    #[error("cannot read the API key file {path}: {message}")]
    Unreadable { path: PathBuf, message: String },
    #[error("the API key file {0} holds no key")]
    Empty(PathBuf),
    #[error(
        "an API key must be at least {MIN_KEY_CHARS} characters of printable ASCII without spaces ({0})"
    )]
    Weak(String),
}

/// The keys a server accepts.
pub struct ApiKeys {
    /// Keys given on the command line or in the environment.
    fixed: Vec<[u8; 32]>,
    file: Option<KeyFile>,
}

struct KeyFile {
    path: PathBuf,
    /// The file's keys and the (modification time, length) they were read at.
    state: RwLock<(Vec<[u8; 32]>, Option<(SystemTime, u64)>)>,
}

fn digest(key: &str) -> [u8; 32] {
    Sha256::digest(key.as_bytes()).into()
}

fn fingerprint(digest: &[u8; 32]) -> String {
    digest.iter().map(|b| format!("{b:02x}")).collect()
}

fn checked(key: &str, origin: &str) -> Result<[u8; 32], KeyError> {
    let ok = key.chars().count() >= MIN_KEY_CHARS && key.bytes().all(|b| b.is_ascii_graphic());
    if ok {
        Ok(digest(key))
    } else {
        Err(KeyError::Weak(origin.to_string()))
    }
}

/// The keys of a key file: one per line; blank lines and lines starting
/// with `#` are skipped, surrounding white space is not part of a key.
fn read_key_file(path: &Path) -> Result<Vec<[u8; 32]>, KeyError> {
    let text = std::fs::read_to_string(path).map_err(|e| KeyError::Unreadable {
        path: path.to_path_buf(),
        message: e.to_string(),
    })?;
    let mut keys = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        keys.push(checked(
            line,
            &format!("{} line {}", path.display(), i + 1),
        )?);
    }
    if keys.is_empty() {
        return Err(KeyError::Empty(path.to_path_buf()));
    }
    Ok(keys)
}

fn stamp(path: &Path) -> Option<(SystemTime, u64)> {
    let meta = std::fs::metadata(path).ok()?;
    Some((meta.modified().ok()?, meta.len()))
}

impl ApiKeys {
    /// The keys of `--api-key` and `--api-key-file`; `None` when neither is
    /// given (no key is required).
    pub fn new(key: Option<&str>, file: Option<&Path>) -> Result<Option<ApiKeys>, KeyError> {
        let fixed = match key {
            Some(k) => vec![checked(k, "--api-key / HYBRIDPF_API_KEY")?],
            None => Vec::new(),
        };
        let file = match file {
            Some(path) => {
                let at = stamp(path);
                let keys = read_key_file(path)?;
                Some(KeyFile {
                    path: path.to_path_buf(),
                    state: RwLock::new((keys, at)),
                })
            }
            None => None,
        };
        if fixed.is_empty() && file.is_none() {
            return Ok(None);
        }
        Ok(Some(ApiKeys { fixed, file }))
    }

    /// Re-reads the key file if it changed, so that keys rotate without a
    /// restart (a mounted Kubernetes secret changes in place). A file that
    /// cannot be read or holds no key keeps the keys it last held: a
    /// half-written file must not lock every client out.
    pub fn reload(&self) {
        let Some(file) = &self.file else { return };
        let at = stamp(&file.path);
        if at == file.state.read().expect("key lock").1 {
            return;
        }
        match read_key_file(&file.path) {
            Ok(keys) => {
                let count = keys.len();
                *file.state.write().expect("key lock") = (keys, at);
                tracing::info!(path = %file.path.display(), keys = count, "API keys re-read");
            }
            Err(e) => tracing::warn!(error = %e, "API keys kept as they were"),
        }
    }

    /// The caller a request's `Authorization` value names, or 401.
    pub fn check(&self, authorization: Option<&[u8]>) -> Result<Caller, ServiceError> {
        let refuse = |why: &str| ServiceError::Unauthenticated(why.to_string());
        let Some(value) = authorization else {
            return Err(refuse(
                "this server requires an API key: send `Authorization: Bearer KEY`",
            ));
        };
        let token = std::str::from_utf8(value)
            .ok()
            .and_then(|v| v.split_once(' '))
            .filter(|(scheme, _)| scheme.eq_ignore_ascii_case("bearer"))
            .map(|(_, token)| token.trim());
        let Some(token) = token else {
            return Err(refuse("the Authorization header must be `Bearer KEY`"));
        };
        let presented = digest(token);
        // Every key is compared, in constant time each.
        let mut matched: Option<[u8; 32]> = None;
        let mut consider = |known: &[u8; 32]| {
            if bool::from(presented.ct_eq(known)) {
                matched = Some(*known);
            }
        };
        self.fixed.iter().for_each(&mut consider);
        if let Some(file) = &self.file {
            file.state
                .read()
                .expect("key lock")
                .0
                .iter()
                .for_each(&mut consider);
        }
        match matched {
            Some(known) => Ok(Caller::Key(fingerprint(&known))),
            None => Err(refuse("the API key is not valid")),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const KEY: &str = "0123456789abcdef-key";

    fn bearer(key: &str) -> Vec<u8> {
        format!("Bearer {key}").into_bytes()
    }

    #[test]
    fn only_a_known_key_in_a_bearer_header_passes() {
        let keys = ApiKeys::new(Some(KEY), None).unwrap().unwrap();
        let caller = keys.check(Some(&bearer(KEY))).unwrap();
        assert_eq!(caller, Caller::Key(fingerprint(&digest(KEY))));
        assert_eq!(
            keys.check(Some(format!("bearer  {KEY}").as_bytes()))
                .unwrap(),
            caller
        );
        for bad in [
            bearer("0123456789abcdef-kez"),
            bearer(""),
            KEY.as_bytes().to_vec(),
            format!("Basic {KEY}").into_bytes(),
            vec![0xff, 0xfe],
        ] {
            let e = keys.check(Some(&bad)).unwrap_err();
            assert_eq!(e.mapping().http, 401, "{bad:?}");
            assert!(!e.public_message().contains(KEY));
        }
        assert_eq!(keys.check(None).unwrap_err().mapping().http, 401);
    }

    #[test]
    fn no_key_given_requires_none_and_weak_keys_are_refused() {
        assert!(ApiKeys::new(None, None).unwrap().is_none());
        assert!(matches!(
            ApiKeys::new(Some("short"), None),
            Err(KeyError::Weak(_))
        ));
        assert!(matches!(
            ApiKeys::new(Some("sixteen chars but spaces"), None),
            Err(KeyError::Weak(_))
        ));
    }

    #[test]
    fn a_key_file_rotates_without_a_restart_and_a_broken_one_keeps_the_keys() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("keys");
        let (old, new) = ("old-key-0123456789", "new-key-0123456789");
        std::fs::write(&path, format!("# rotation\n{old}\n\n")).unwrap();
        let keys = ApiKeys::new(None, Some(&path)).unwrap().unwrap();
        assert!(keys.check(Some(&bearer(old))).is_ok());
        assert!(keys.check(Some(&bearer(new))).is_err());

        // Both while clients move, then the new one alone. The length
        // changes with each write, so the change is seen whatever the
        // file system's time resolution.
        std::fs::write(&path, format!("{old}\n{new}\n")).unwrap();
        keys.reload();
        assert!(keys.check(Some(&bearer(old))).is_ok());
        assert!(keys.check(Some(&bearer(new))).is_ok());
        std::fs::write(&path, format!("{new}\n")).unwrap();
        keys.reload();
        assert!(keys.check(Some(&bearer(old))).is_err());
        assert!(keys.check(Some(&bearer(new))).is_ok());

        std::fs::write(&path, "# nothing yet\n").unwrap();
        keys.reload();
        assert!(
            keys.check(Some(&bearer(new))).is_ok(),
            "an empty file keeps the keys"
        );
        std::fs::remove_file(&path).unwrap();
        keys.reload();
        assert!(
            keys.check(Some(&bearer(new))).is_ok(),
            "a missing file keeps the keys"
        );

        std::fs::write(&path, "").unwrap();
        assert!(matches!(
            ApiKeys::new(None, Some(&path)),
            Err(KeyError::Empty(_))
        ));
    }

    #[test]
    fn a_jobs_owner_alone_sees_it_once_keys_are_required() {
        let (a, b) = (Caller::Key("aa".into()), Caller::Key("bb".into()));
        assert!(a.may_see(Some("aa")));
        assert!(!b.may_see(Some("aa")));
        assert!(a.may_see(None), "a job made without keys is anyone's");
        assert!(
            Caller::Anyone.may_see(Some("aa")),
            "no keys now: as before keys"
        );
        assert_eq!(a.owner().as_deref(), Some("aa"));
        assert_eq!(Caller::Anyone.owner(), None);
    }
}
