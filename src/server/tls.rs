//! TLS on both listeners (`--tls-cert`, `--tls-key`): rustls with the ring
//! provider for HTTP (through axum-server) and tonic's own rustls support
//! for gRPC, from the same PEM files. No OpenSSL.

use std::path::Path;
use std::sync::Arc;

use rustls::pki_types::pem::PemObject;
use rustls::pki_types::{CertificateDer, PrivateKeyDer};

use crate::files::CliError;

/// The rustls crypto provider of both listeners and `hybridpf health`:
/// ring. rustls deprecates it for its lack of post-quantum key exchange;
/// aws-lc-rs, which has it, would add a CMake and C build of its own to
/// every build of the workspace. Clients negotiate X25519 or the NIST curves.
#[allow(deprecated)]
pub fn crypto_provider() -> Arc<rustls::crypto::CryptoProvider> {
    Arc::new(rustls::crypto::ring::default_provider())
}

/// The certificate chain and key, read and checked once at start.
pub struct TlsFiles {
    cert_pem: Vec<u8>,
    key_pem: Vec<u8>,
}

fn read(path: &Path, what: &str) -> Result<Vec<u8>, CliError> {
    std::fs::read(path)
        .map_err(|e| CliError::Usage(format!("cannot read {what} {}: {e}", path.display())))
}

impl TlsFiles {
    /// Reads both files and checks that they make a usable server identity
    /// (a refusal at start, not at the first handshake).
    pub fn load(cert: &Path, key: &Path) -> Result<TlsFiles, CliError> {
        let files = TlsFiles {
            cert_pem: read(cert, "--tls-cert")?,
            key_pem: read(key, "--tls-key")?,
        };
        files.http_config()?;
        Ok(files)
    }

    /// The HTTP listener's rustls configuration (HTTP/1.1 by ALPN, as the
    /// plain listener speaks).
    pub fn http_config(&self) -> Result<Arc<rustls::ServerConfig>, CliError> {
        let bad = |e: String| CliError::Usage(format!("--tls-cert / --tls-key: {e}"));
        let certs: Vec<CertificateDer<'static>> = CertificateDer::pem_slice_iter(&self.cert_pem)
            .collect::<Result<_, _>>()
            .map_err(|e| bad(format!("the certificate file is not PEM: {e}")))?;
        if certs.is_empty() {
            return Err(bad("the certificate file holds no certificate".into()));
        }
        let key = PrivateKeyDer::from_pem_slice(&self.key_pem)
            .map_err(|e| bad(format!("the key file holds no private key: {e}")))?;
        let mut config = rustls::ServerConfig::builder_with_provider(crypto_provider())
            .with_safe_default_protocol_versions()
            .map_err(|e| bad(e.to_string()))?
            .with_no_client_auth()
            .with_single_cert(certs, key)
            .map_err(|e| bad(e.to_string()))?;
        config.alpn_protocols = vec![b"http/1.1".to_vec()];
        Ok(Arc::new(config))
    }

    /// The gRPC listener's configuration (tonic negotiates h2 itself).
    pub fn grpc_config(&self) -> tonic::transport::ServerTlsConfig {
        tonic::transport::ServerTlsConfig::new().identity(tonic::transport::Identity::from_pem(
            &self.cert_pem,
            &self.key_pem,
        ))
    }
}
