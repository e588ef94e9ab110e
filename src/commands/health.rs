//! `hybridpf health`: probes a running service's `/readyz` (or `/healthz`)
//! and exits 0 only on 200, for container HEALTHCHECKs and scripts. Plain
//! HTTP/1.1 over std's TcpStream (TLS through rustls when the service
//! serves it), so an image needs no curl, and the probe costs no runtime.

use std::io::{Read, Write};
use std::net::{SocketAddr, TcpStream, ToSocketAddrs};
use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;

use rustls::client::danger::{HandshakeSignatureValid, ServerCertVerified, ServerCertVerifier};
use rustls::pki_types::pem::PemObject;
use rustls::pki_types::{CertificateDer, ServerName, UnixTime};
use rustls::{DigitallySignedStruct, SignatureScheme};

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
    /// Probe over TLS, trusting exactly this certificate (the service's own
    /// `--tls-cert`, whose variable this shares: a probe on loopback cannot
    /// check a name made for the service's public address).
    #[arg(long, env = "HYBRIDPF_TLS_CERT")]
    pub tls_cert: Option<PathBuf>,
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
    let pinned = match &args.tls_cert {
        Some(path) => Some(Pinned::read(path)?),
        None => None,
    };
    let status = probe(addr, &args.path, timeout, pinned)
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

/// The status code of `GET path`, over TLS when a certificate is pinned.
fn probe(
    addr: SocketAddr,
    path: &str,
    timeout: Duration,
    pinned: Option<Pinned>,
) -> std::io::Result<u16> {
    let stream = TcpStream::connect_timeout(&addr, timeout)?;
    stream.set_read_timeout(Some(timeout))?;
    stream.set_write_timeout(Some(timeout))?;
    match pinned {
        None => exchange(stream, addr, path),
        Some(pinned) => {
            let config = pinned.client_config().map_err(std::io::Error::other)?;
            // The name is not checked (the pinned certificate is); rustls
            // needs one for SNI.
            let name = ServerName::try_from("localhost").expect("a valid name");
            let connection =
                rustls::ClientConnection::new(config, name).map_err(std::io::Error::other)?;
            exchange(rustls::StreamOwned::new(connection, stream), addr, path)
        }
    }
}

fn exchange(mut stream: impl Read + Write, addr: SocketAddr, path: &str) -> std::io::Result<u16> {
    write!(
        stream,
        "GET {path} HTTP/1.1\r\nHost: {addr}\r\nUser-Agent: hybridpf-health\r\nConnection: close\r\n\r\n"
    )?;
    stream.flush()?;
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

/// Trusts one certificate, byte for byte, and checks the handshake's
/// signatures with it as any verifier does.
#[derive(Debug)]
struct Pinned {
    leaf: CertificateDer<'static>,
    provider: Arc<rustls::crypto::CryptoProvider>,
}

impl Pinned {
    fn read(path: &std::path::Path) -> Result<Pinned, CliError> {
        let bad = |e: String| CliError::Usage(format!("--tls-cert {}: {e}", path.display()));
        let pem = std::fs::read(path).map_err(|e| bad(e.to_string()))?;
        let leaf = CertificateDer::pem_slice_iter(&pem)
            .next()
            .ok_or_else(|| bad("no certificate in the file".into()))?
            .map_err(|e| bad(e.to_string()))?;
        Ok(Pinned {
            leaf,
            provider: crate::server::tls::crypto_provider(),
        })
    }

    fn client_config(self) -> Result<Arc<rustls::ClientConfig>, rustls::Error> {
        let provider = self.provider.clone();
        let config = rustls::ClientConfig::builder_with_provider(provider)
            .with_safe_default_protocol_versions()?
            .dangerous()
            .with_custom_certificate_verifier(Arc::new(self))
            .with_no_client_auth();
        Ok(Arc::new(config))
    }
}

impl ServerCertVerifier for Pinned {
    fn verify_server_cert(
        &self,
        end_entity: &CertificateDer<'_>,
        _intermediates: &[CertificateDer<'_>],
        _server_name: &ServerName<'_>,
        _ocsp_response: &[u8],
        _now: UnixTime,
    ) -> Result<ServerCertVerified, rustls::Error> {
        if end_entity.as_ref() == self.leaf.as_ref() {
            Ok(ServerCertVerified::assertion())
        } else {
            Err(rustls::Error::InvalidCertificate(
                rustls::CertificateError::UnknownIssuer,
            ))
        }
    }

    fn verify_tls12_signature(
        &self,
        message: &[u8],
        cert: &CertificateDer<'_>,
        dss: &DigitallySignedStruct,
    ) -> Result<HandshakeSignatureValid, rustls::Error> {
        rustls::crypto::verify_tls12_signature(
            message,
            cert,
            dss,
            &self.provider.signature_verification_algorithms,
        )
    }

    fn verify_tls13_signature(
        &self,
        message: &[u8],
        cert: &CertificateDer<'_>,
        dss: &DigitallySignedStruct,
    ) -> Result<HandshakeSignatureValid, rustls::Error> {
        rustls::crypto::verify_tls13_signature(
            message,
            cert,
            dss,
            &self.provider.signature_verification_algorithms,
        )
    }

    fn supported_verify_schemes(&self) -> Vec<SignatureScheme> {
        self.provider
            .signature_verification_algorithms
            .supported_schemes()
    }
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
