//! `hybridpf health`: probes a running service's `/readyz` (or `/healthz`)
//! and exits 0 only on 200, for container HEALTHCHECKs and scripts. Plain
//! HTTP/1.1 over std's TcpStream, so an image needs no curl, and the probe
//! costs no runtime or client library.

use std::io::{Read, Write};
use std::net::{SocketAddr, TcpStream, ToSocketAddrs};
use std::time::Duration;

use clap::Args;

use crate::files::CliError;

#[derive(Args)]
pub struct HealthArgs {
    /// The service's HTTP address (as `serve --http`; an unspecified address
    /// such as 0.0.0.0 is probed on loopback).
    #[arg(long, env = "HYBRIDPF_HTTP", default_value = "127.0.0.1:8080")]
    pub http: String,
    /// Path to probe: `/readyz` (serving) or `/healthz` (process alive).
    #[arg(long, default_value = "/readyz")]
    pub path: String,
    /// Connect and read timeout, seconds.
    #[arg(long, default_value_t = 3.0)]
    pub timeout_s: f64,
}

pub fn run(args: HealthArgs) -> Result<(), CliError> {
    if !args.path.starts_with('/') || args.path.chars().any(|c| c.is_whitespace()) {
        return Err(CliError::Usage(format!(
            "--path {:?} is not a path",
            args.path
        )));
    }
    let timeout = Duration::try_from_secs_f64(args.timeout_s)
        .ok()
        .filter(|t| !t.is_zero())
        .ok_or_else(|| CliError::Usage("--timeout-s must be positive".into()))?;
    let addr = probe_address(&args.http)?;
    let status = probe(addr, &args.path, timeout)
        .map_err(|e| CliError::Pipeline(format!("{addr}{}: {e}", args.path)))?;
    if status == 200 {
        println!("{addr}{}: 200", args.path);
        Ok(())
    } else {
        Err(CliError::Pipeline(format!(
            "{addr}{}: HTTP {status}",
            args.path
        )))
    }
}

/// The address to connect to: the listen address, loopback when it is unspecified.
fn probe_address(http: &str) -> Result<SocketAddr, CliError> {
    let mut addr = http
        .to_socket_addrs()
        .map_err(|e| CliError::Usage(format!("--http {http}: {e}")))?
        .next()
        .ok_or_else(|| CliError::Usage(format!("--http {http}: no address")))?;
    if addr.ip().is_unspecified() {
        addr.set_ip(match addr {
            SocketAddr::V4(_) => std::net::Ipv4Addr::LOCALHOST.into(),
            SocketAddr::V6(_) => std::net::Ipv6Addr::LOCALHOST.into(),
        });
    }
    Ok(addr)
}

/// The status code of `GET path`.
fn probe(addr: SocketAddr, path: &str, timeout: Duration) -> std::io::Result<u16> {
    let mut stream = TcpStream::connect_timeout(&addr, timeout)?;
    stream.set_read_timeout(Some(timeout))?;
    stream.set_write_timeout(Some(timeout))?;
    write!(
        stream,
        "GET {path} HTTP/1.1\r\nHost: {addr}\r\nUser-Agent: hybridpf-health\r\nConnection: close\r\n\r\n"
    )?;
    // The status line is all we need; read at most a small head.
    let mut head = Vec::with_capacity(256);
    let mut buf = [0u8; 256];
    while !head.windows(2).any(|w| w == b"\r\n") && head.len() < 4096 {
        let n = stream.read(&mut buf)?;
        if n == 0 {
            break;
        }
        head.extend_from_slice(&buf[..n]);
    }
    parse_status(&head).ok_or_else(|| {
        std::io::Error::new(
            std::io::ErrorKind::InvalidData,
            "no HTTP status line in the answer",
        )
    })
}

fn parse_status(head: &[u8]) -> Option<u16> {
    let line = head.split(|&b| b == b'\n').next()?;
    let line = std::str::from_utf8(line).ok()?.trim_end();
    let mut parts = line.split(' ');
    let version = parts.next()?;
    if !version.starts_with("HTTP/") {
        return None;
    }
    parts
        .next()?
        .parse()
        .ok()
        .filter(|s| (100..600).contains(s))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn status_lines() {
        assert_eq!(
            parse_status(b"HTTP/1.1 200 OK\r\ncontent-length: 5\r\n"),
            Some(200)
        );
        assert_eq!(
            parse_status(b"HTTP/1.1 503 Service Unavailable\r\n"),
            Some(503)
        );
        assert_eq!(parse_status(b"SSH-2.0-OpenSSH\r\n"), None);
        assert_eq!(parse_status(b"HTTP/1.1 abc\r\n"), None);
        assert_eq!(parse_status(b""), None);
    }

    #[test]
    fn unspecified_is_probed_on_loopback() {
        assert_eq!(
            probe_address("0.0.0.0:8080").unwrap(),
            "127.0.0.1:8080".parse().unwrap()
        );
        assert_eq!(
            probe_address("[::]:80").unwrap(),
            "[::1]:80".parse().unwrap()
        );
        assert_eq!(
            probe_address("10.1.2.3:9").unwrap(),
            "10.1.2.3:9".parse().unwrap()
        );
    }
}
