//! Frame-stream access control: loopback by default, and a pre-shared key with an
//! HMAC-SHA256 challenge-response for anything else (docs/protocol.md, "Frame stream
//! authentication").
//!
//! With a key configured, the server opens every connection with [`CHALLENGE_MAGIC`] and a
//! fresh 32-byte nonce from the operating system; the client answers with
//! `HMAC-SHA256(key, CONTEXT || nonce)` (32 bytes); the server compares it in constant time
//! and answers one byte, [`ACCEPTED`] or [`REFUSED`]. Only then do frames flow. Without a key
//! (loopback only) the stream starts at once, as before.

use std::io::{self, Read, Write};
use std::net::{SocketAddr, TcpStream};
use std::path::Path;
use std::time::Duration;
use std::vec::Vec;

use hmac::{Hmac, Mac};
use sha2::Sha256;

/// The server's first bytes on an authenticated stream.
pub const CHALLENGE_MAGIC: &[u8; 16] = b"AUTOSCOPE-AUTH1\n";
/// Bytes of the nonce that follows the magic.
pub const NONCE_LEN: usize = 32;
/// Bytes of the client's answer.
pub const MAC_LEN: usize = 32;
/// What the MAC covers before the nonce (binds it to this protocol).
pub const CONTEXT: &[u8] = b"autoscope-stream-v1";
/// The server's verdict: the stream may start.
pub const ACCEPTED: u8 = 0x01;
/// The server's verdict: wrong answer; the server closes the connection.
pub const REFUSED: u8 = 0x00;
/// Shortest pre-shared key accepted, bytes.
pub const MIN_KEY_LEN: usize = 16;

/// Who may stream frames to the controller, and how long a connection may stay silent.
#[derive(Debug, Clone)]
pub struct StreamSecurity {
    /// Accept a non-loopback listen address (needs `key`).
    pub allow_remote: bool,
    /// The pre-shared key; with it, every connection must authenticate.
    pub key: Option<Vec<u8>>,
    /// The handshake must complete within this time.
    pub handshake_timeout: Duration,
    /// A connection that sends nothing for this long is closed.
    pub idle_timeout: Duration,
}

impl Default for StreamSecurity {
    fn default() -> Self {
        Self {
            allow_remote: false,
            key: None,
            handshake_timeout: Duration::from_secs(1),
            idle_timeout: Duration::from_secs(2),
        }
    }
}

impl StreamSecurity {
    /// Checks a listen address against the policy: loopback, or `allow_remote` with a key.
    pub fn check_listen(&self, addr: &SocketAddr) -> Result<(), ListenRefused> {
        if addr.ip().is_loopback() {
            return Ok(());
        }
        if !self.allow_remote {
            return Err(ListenRefused::RemoteNotAllowed(*addr));
        }
        if self.key.is_none() {
            return Err(ListenRefused::NoKey(*addr));
        }
        Ok(())
    }
}

/// Why the frame stream may not listen on an address.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ListenRefused {
    /// Not a loopback address, and remote streams are not allowed.
    RemoteNotAllowed(SocketAddr),
    /// Remote streams are allowed, but no pre-shared key is configured.
    NoKey(SocketAddr),
}

impl std::fmt::Display for ListenRefused {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::RemoteNotAllowed(addr) => write!(
                f,
                "the frame stream listens on loopback only; {addr} needs --allow-remote and a \
                 pre-shared key (--stream-key-file)"
            ),
            Self::NoKey(addr) => write!(
                f,
                "a non-loopback frame stream ({addr}) needs a pre-shared key (--stream-key-file)"
            ),
        }
    }
}

impl std::error::Error for ListenRefused {}

/// A pre-shared key file that cannot be used: its path and why.
#[derive(Debug)]
pub struct KeyFileError {
    /// The file.
    pub path: std::path::PathBuf,
    /// Why.
    pub problem: KeyFileProblem,
}

/// What is wrong with a key file.
#[derive(Debug)]
pub enum KeyFileProblem {
    /// It could not be read.
    Unreadable(io::Error),
    /// It holds fewer than [`MIN_KEY_LEN`] bytes (after trimming white space).
    TooShort {
        /// The bytes it holds.
        len: usize,
    },
}

impl std::fmt::Display for KeyFileError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let path = self.path.display();
        match &self.problem {
            KeyFileProblem::Unreadable(e) => write!(f, "cannot read key file {path}: {e}"),
            KeyFileProblem::TooShort { len } => write!(
                f,
                "key file {path} holds {len} bytes; a key has at least {MIN_KEY_LEN}"
            ),
        }
    }
}

impl std::error::Error for KeyFileError {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        match &self.problem {
            KeyFileProblem::Unreadable(e) => Some(e),
            KeyFileProblem::TooShort { .. } => None,
        }
    }
}

/// Reads a pre-shared key file: its bytes, surrounding white space removed; at least
/// [`MIN_KEY_LEN`] bytes.
pub fn read_key_file(path: &Path) -> Result<Vec<u8>, KeyFileError> {
    let fail = |problem| KeyFileError {
        path: path.to_path_buf(),
        problem,
    };
    let bytes = std::fs::read(path).map_err(|e| fail(KeyFileProblem::Unreadable(e)))?;
    let key = bytes.trim_ascii().to_vec();
    if key.len() < MIN_KEY_LEN {
        return Err(fail(KeyFileProblem::TooShort { len: key.len() }));
    }
    Ok(key)
}

/// The answer to `nonce` under `key`.
pub fn answer(key: &[u8], nonce: &[u8; NONCE_LEN]) -> [u8; MAC_LEN] {
    let mut mac = Hmac::<Sha256>::new_from_slice(key).unwrap_or_else(|_| {
        // HMAC takes keys of any length; this branch cannot be reached.
        Hmac::<Sha256>::new_from_slice(&[0u8; 32]).expect("a 32-byte key")
    });
    mac.update(CONTEXT);
    mac.update(nonce);
    mac.finalize().into_bytes().into()
}

/// The server side: challenges `conn` and checks its answer within the handshake timeout.
/// `Ok(true)` when the client proved the key.
pub fn server_handshake(conn: &mut TcpStream, key: &[u8], timeout: Duration) -> io::Result<bool> {
    let mut nonce = [0u8; NONCE_LEN];
    getrandom::fill(&mut nonce).map_err(|e| io::Error::other(std::format!("{e}")))?;
    conn.set_read_timeout(Some(timeout))?;
    conn.set_write_timeout(Some(timeout))?;
    conn.write_all(CHALLENGE_MAGIC)?;
    conn.write_all(&nonce)?;
    let mut got = [0u8; MAC_LEN];
    conn.read_exact(&mut got)?;
    let mut mac = Hmac::<Sha256>::new_from_slice(key).map_err(io::Error::other)?;
    mac.update(CONTEXT);
    mac.update(&nonce);
    let ok = mac.verify_slice(&got).is_ok();
    conn.write_all(&[if ok { ACCEPTED } else { REFUSED }])?;
    Ok(ok)
}

/// The client side: answers the server's challenge with `key`; an error names what failed
/// (no challenge, a refused key).
pub fn client_handshake(conn: &mut TcpStream, key: &[u8], timeout: Duration) -> io::Result<()> {
    conn.set_read_timeout(Some(timeout))?;
    let mut magic = [0u8; CHALLENGE_MAGIC.len()];
    conn.read_exact(&mut magic).map_err(|e| {
        io::Error::new(
            e.kind(),
            std::format!("the controller sent no authentication challenge ({e})"),
        )
    })?;
    if &magic != CHALLENGE_MAGIC {
        return Err(io::Error::new(
            io::ErrorKind::InvalidData,
            "the controller's first bytes are not an authentication challenge",
        ));
    }
    let mut nonce = [0u8; NONCE_LEN];
    conn.read_exact(&mut nonce)?;
    conn.write_all(&answer(key, &nonce))?;
    let mut verdict = [0u8; 1];
    conn.read_exact(&mut verdict)?;
    conn.set_read_timeout(None)?;
    if verdict[0] == ACCEPTED {
        Ok(())
    } else {
        Err(io::Error::new(
            io::ErrorKind::PermissionDenied,
            "the controller refused the stream key",
        ))
    }
}
