//! One error type for the service, mapped once to an HTTP status and a gRPC
//! code (the table in docs/api.md, "Errors"), with an exhaustive match.

use hybridpf_engine::EngineError;
use hybridpf_pointcloud::FormatError;
use thiserror::Error;

#[derive(Debug, Error, Clone, PartialEq)]
pub enum ServiceError {
    #[error("{0}")]
    Malformed(String),
    #[error("{0}")]
    TooLarge(String),
    #[error("{0}")]
    UnsupportedFormat(String),
    /// Refused for load; `retry_after_s` is when the admitted work will have
    /// drained enough (HTTP Retry-After, gRPC `retry-after` metadata).
    #[error("{message}")]
    QueueFull { message: String, retry_after_s: u64 },
    /// No API key, or not one the server knows (the key itself never appears).
    #[error("{0}")]
    Unauthenticated(String),
    #[error("{0}")]
    NotFound(String),
    /// The resource is not in a state that allows the request (a job's
    /// result before it is done).
    #[error("{0}")]
    Conflict(String),
    #[error("{0}")]
    Unavailable(String),
    #[error("{0}")]
    DeadlineExceeded(String),
    #[error("internal error")]
    Internal(String),
}

/// HTTP status, gRPC code, and the `error_type` string of the JSON body.
pub struct Mapping {
    pub http: u16,
    pub grpc: tonic::Code,
    pub error_type: &'static str,
}

impl ServiceError {
    pub fn mapping(&self) -> Mapping {
        use tonic::Code;
        let (http, grpc, error_type) = match self {
            ServiceError::Malformed(_) => (400, Code::InvalidArgument, "malformed_input"),
            ServiceError::TooLarge(_) => (413, Code::OutOfRange, "too_large"),
            ServiceError::UnsupportedFormat(_) => {
                (415, Code::InvalidArgument, "unsupported_format")
            }
            ServiceError::QueueFull { .. } => (429, Code::ResourceExhausted, "queue_full"),
            ServiceError::Unauthenticated(_) => (401, Code::Unauthenticated, "unauthenticated"),
            ServiceError::NotFound(_) => (404, Code::NotFound, "not_found"),
            ServiceError::Conflict(_) => (409, Code::FailedPrecondition, "conflict"),
            ServiceError::Unavailable(_) => (503, Code::Unavailable, "unavailable"),
            ServiceError::DeadlineExceeded(_) => (504, Code::DeadlineExceeded, "deadline_exceeded"),
            ServiceError::Internal(_) => (500, Code::Internal, "internal"),
        };
        Mapping {
            http,
            grpc,
            error_type,
        }
    }

    /// Seconds after which a refused request may be retried.
    pub fn retry_after_s(&self) -> Option<u64> {
        match self {
            ServiceError::QueueFull { retry_after_s, .. } => Some(*retry_after_s),
            _ => None,
        }
    }

    /// The message a client sees: internal details stay in the server log.
    pub fn public_message(&self) -> String {
        self.to_string()
    }
}

impl From<EngineError> for ServiceError {
    fn from(e: EngineError) -> Self {
        match e {
            EngineError::QueueFull { retry_after_s, .. }
            | EngineError::Busy { retry_after_s, .. } => ServiceError::QueueFull {
                message: e.to_string(),
                retry_after_s,
            },
            EngineError::TooLarge { .. } => ServiceError::TooLarge(e.to_string()),
            EngineError::DeadlineExceeded => ServiceError::DeadlineExceeded(e.to_string()),
            EngineError::ShuttingDown => ServiceError::Unavailable(e.to_string()),
            EngineError::Empty => ServiceError::Malformed(e.to_string()),
            EngineError::Executor(msg) => ServiceError::Internal(msg),
        }
    }
}

impl From<FormatError> for ServiceError {
    fn from(e: FormatError) -> Self {
        if e.is_too_large() {
            ServiceError::TooLarge(e.to_string())
        } else if e.is_unsupported_format() {
            ServiceError::UnsupportedFormat(e.to_string())
        } else {
            ServiceError::Malformed(e.to_string())
        }
    }
}
