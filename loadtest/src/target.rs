//! Where a load test may send load: loopback, or (with `--allow-private`) the
//! private addresses of a local container network such as compose's. Anything
//! else is refused before a single request leaves, so a mistyped address cannot
//! load someone else's service.

use std::net::{IpAddr, SocketAddr, ToSocketAddrs};

#[derive(Debug, thiserror::Error)]
pub enum TargetError {
    #[error("{0}: cannot resolve: {1}")]
    Resolve(String, std::io::Error),
    #[error("{0} resolves to nothing")]
    Empty(String),
    #[error(
        "{target} resolves to {addr}, which is not loopback{private}: the load test only runs against this machine or a local container network"
    )]
    Refused {
        target: String,
        addr: IpAddr,
        private: &'static str,
    },
    #[error("{0} is not host:port")]
    Malformed(String),
}

/// True for addresses a load test may reach.
pub fn allowed(ip: IpAddr, allow_private: bool) -> bool {
    if ip.is_loopback() {
        return true;
    }
    allow_private
        && match ip {
            IpAddr::V4(v4) => v4.is_private(),
            // Unique local (fc00::/7), as container networks use.
            IpAddr::V6(v6) => (v6.segments()[0] & 0xfe00) == 0xfc00,
        }
}

/// Resolves `host:port` and checks every address it resolves to.
pub fn check(host_port: &str, allow_private: bool) -> Result<SocketAddr, TargetError> {
    if !host_port.contains(':') {
        return Err(TargetError::Malformed(host_port.into()));
    }
    let addrs: Vec<SocketAddr> = host_port
        .to_socket_addrs()
        .map_err(|e| TargetError::Resolve(host_port.into(), e))?
        .collect();
    let first = *addrs
        .first()
        .ok_or_else(|| TargetError::Empty(host_port.into()))?;
    for a in &addrs {
        if !allowed(a.ip(), allow_private) {
            return Err(TargetError::Refused {
                target: host_port.into(),
                addr: a.ip(),
                private: if allow_private {
                    " or private"
                } else {
                    " (pass --allow-private for a compose network)"
                },
            });
        }
    }
    Ok(first)
}

/// `host:port` of an `http://host:port[/...]` URL.
pub fn host_port_of_url(url: &str) -> Result<String, TargetError> {
    let rest = url
        .strip_prefix("http://")
        .ok_or_else(|| TargetError::Malformed(format!("{url} (only http:// URLs)")))?;
    let host = rest.split('/').next().unwrap_or_default();
    if host.is_empty() || host.contains('@') {
        return Err(TargetError::Malformed(url.into()));
    }
    Ok(if host.contains(':') && !host.ends_with(']') {
        host.to_string()
    } else {
        format!("{host}:80")
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn loopback_always_private_only_when_asked_public_never() {
        assert!(check("127.0.0.1:8080", false).is_ok());
        assert!(check("[::1]:8080", false).is_ok());
        assert!(check("localhost:8080", false).is_ok());
        assert!(check("172.18.0.3:8080", false).is_err());
        assert!(check("172.18.0.3:8080", true).is_ok());
        assert!(check("10.0.0.1:1", true).is_ok());
        assert!(check("8.8.8.8:53", true).is_err());
        assert!(check("1.1.1.1:443", false).is_err());
        assert!(check("[2001:db8::1]:80", true).is_err());
        assert!(check("[fd00::5]:80", true).is_ok());
        assert!(check("no-port", false).is_err());
    }

    #[test]
    fn urls() {
        assert_eq!(
            host_port_of_url("http://127.0.0.1:8080/filter").unwrap(),
            "127.0.0.1:8080"
        );
        assert_eq!(
            host_port_of_url("http://localhost").unwrap(),
            "localhost:80"
        );
        assert!(host_port_of_url("https://127.0.0.1:8080").is_err());
        assert!(host_port_of_url("http://user@evil:80").is_err());
    }
}
