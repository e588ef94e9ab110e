//! The real `hybridpf serve` on ephemeral ports, for the service tests and
//! the service benchmark (both include this file with `#[path]`).

use std::io::{BufRead, BufReader};
use std::process::{Child, Command, Stdio};

/// A running server; killed when dropped.
pub struct Server {
    /// The server process (tests signal it and wait for it).
    pub child: Child,
    pub http: String,
    #[allow(dead_code)] // the benchmark speaks HTTP only
    pub grpc: String,
}

impl Drop for Server {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

impl Server {
    /// Starts `hybridpf serve` on 127.0.0.1:0 for both protocols with `extra`
    /// flags and reads the addresses it prints; does not wait for readiness.
    pub fn spawn<S: AsRef<std::ffi::OsStr>>(extra: &[S]) -> Server {
        let mut child = Command::new(env!("CARGO_BIN_EXE_hybridpf"))
            .args(["serve", "--http", "127.0.0.1:0", "--grpc", "127.0.0.1:0"])
            .args(extra)
            .env("RUST_LOG", "warn")
            .stdout(Stdio::piped())
            .stderr(Stdio::null())
            .spawn()
            .expect("start hybridpf serve");
        let mut line = String::new();
        BufReader::new(child.stdout.take().expect("stdout"))
            .read_line(&mut line)
            .expect("listening line");
        // "listening http=127.0.0.1:PORT grpc=127.0.0.1:PORT"
        let addr = |key: &str| {
            line.split_whitespace()
                .find_map(|w| w.strip_prefix(key))
                .expect("address printed")
                .to_string()
        };
        Server {
            http: format!("http://{}", addr("http=")),
            grpc: format!("http://{}", addr("grpc=")),
            child,
        }
    }
}
