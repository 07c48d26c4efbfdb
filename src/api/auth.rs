//! Who may do what. Two roles, each with its bearer token: the operator's (`api.token`) may
//! start and stop missions; the read-only one (`api.read_token`, for dashboard viewers) may read
//! and stream. Reads take either token, and none at all when `api.open_reads` (the default on
//! loopback). A browser cannot set headers on a WebSocket, so the stream also takes `?token=`.

use axum::extract::FromRequestParts;
use axum::http::request::Parts;
use axum::http::StatusCode;
use rand::RngCore;

use super::error::ApiError;
use super::ApiState;
use crate::config::MIN_TOKEN_LEN;

/// The environment variable the operator's token can come from when the config has none.
pub const TOKEN_ENV: &str = "FLEETLOC_TOKEN";
/// The environment variable the read-only token can come from when the config has none.
pub const READ_TOKEN_ENV: &str = "FLEETLOC_READ_TOKEN";

/// Where the token in use came from (a generated one is printed once at start).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TokenOrigin {
    Config,
    Environment,
    Generated,
}

/// The token: from the config, else from `FLEETLOC_TOKEN`, else 32 random hex digits.
pub fn resolve_token(configured: Option<&str>) -> Result<(String, TokenOrigin), String> {
    if let Some(t) = configured {
        return Ok((t.to_owned(), TokenOrigin::Config));
    }
    match std::env::var(TOKEN_ENV) {
        Ok(t) if t.len() >= MIN_TOKEN_LEN && t.is_ascii() => Ok((t, TokenOrigin::Environment)),
        Ok(_) => Err(format!("{TOKEN_ENV} must be at least {MIN_TOKEN_LEN} ASCII characters")),
        Err(_) => {
            let mut bytes = [0u8; 16];
            rand::rngs::OsRng.fill_bytes(&mut bytes);
            Ok((bytes.iter().map(|b| format!("{b:02x}")).collect(), TokenOrigin::Generated))
        }
    }
}

/// The read-only token: from the config, else from `FLEETLOC_READ_TOKEN`, else none.
pub fn resolve_read_token(configured: Option<&str>) -> Result<Option<String>, String> {
    if let Some(t) = configured {
        return Ok(Some(t.to_owned()));
    }
    match std::env::var(READ_TOKEN_ENV) {
        Ok(t) if t.len() >= MIN_TOKEN_LEN && t.is_ascii() => Ok(Some(t)),
        Ok(_) => Err(format!("{READ_TOKEN_ENV} must be at least {MIN_TOKEN_LEN} ASCII characters")),
        Err(_) => Ok(None),
    }
}

/// Compares in a time that depends only on the length of the guess: every byte of it is looked
/// at whatever matched, so timing tells neither how much was right nor how long the token is.
fn same(given: &[u8], expected: &[u8]) -> bool {
    if expected.is_empty() {
        return false;
    }
    let diff = given.iter().enumerate().fold(u8::from(given.len() != expected.len()), |acc, (i, g)| {
        acc | (g ^ expected[i % expected.len()])
    });
    diff == 0
}

fn bearer(parts: &Parts) -> Option<&str> {
    parts.headers.get(axum::http::header::AUTHORIZATION)?.to_str().ok()?.strip_prefix("Bearer ")
}

fn query_token(parts: &Parts) -> Option<String> {
    let query = parts.uri.query()?;
    form_pairs(query).into_iter().find(|(k, _)| k == "token").map(|(_, v)| v)
}

/// `a=1&b=x%20y` → pairs, percent-decoded (`+` is a space).
pub fn form_pairs(query: &str) -> Vec<(String, String)> {
    query
        .split('&')
        .filter(|p| !p.is_empty())
        .map(|p| {
            let (k, v) = p.split_once('=').unwrap_or((p, ""));
            (percent_decode(k), percent_decode(v))
        })
        .collect()
}

fn percent_decode(s: &str) -> String {
    let bytes = s.as_bytes();
    let mut out = Vec::with_capacity(bytes.len());
    let mut i = 0;
    while i < bytes.len() {
        let hex = bytes.get(i + 1..i + 3).and_then(|h| std::str::from_utf8(h).ok());
        match (bytes[i], hex.and_then(|h| u8::from_str_radix(h, 16).ok())) {
            (b'+', _) => out.push(b' '),
            (b'%', Some(b)) => {
                out.push(b);
                i += 2;
            }
            (b, _) => out.push(b),
        }
        i += 1;
    }
    String::from_utf8_lossy(&out).into_owned()
}

/// What a request may do.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Role {
    Viewer,
    Operator,
}

/// The role of the token given; both tokens are compared, whichever matches.
fn role(state: &ApiState, given: Option<&str>) -> Result<Role, ApiError> {
    let Some(given) = given else {
        return Err(ApiError::unauthorized("this request needs `Authorization: Bearer <token>`"));
    };
    let operator = same(given.as_bytes(), state.token().as_bytes());
    let viewer = state.read_token().is_some_and(|t| same(given.as_bytes(), t.as_bytes()));
    match (operator, viewer) {
        (true, _) => Ok(Role::Operator),
        (false, true) => Ok(Role::Viewer),
        (false, false) => Err(ApiError::unauthorized("wrong token")),
    }
}

/// Proof that a mutating request carried the operator's token (a viewer's gets 403).
pub struct Authorized;

impl FromRequestParts<ApiState> for Authorized {
    type Rejection = ApiError;

    async fn from_request_parts(parts: &mut Parts, state: &ApiState) -> Result<Self, ApiError> {
        match role(state, bearer(parts))? {
            Role::Operator => Ok(Authorized),
            Role::Viewer => Err(ApiError::new(
                StatusCode::FORBIDDEN,
                "this token may only read: starting and stopping missions needs the operator's token",
            )),
        }
    }
}

/// Proof that a read-only request may be answered.
pub struct CanRead;

impl FromRequestParts<ApiState> for CanRead {
    type Rejection = ApiError;

    async fn from_request_parts(parts: &mut Parts, state: &ApiState) -> Result<Self, ApiError> {
        if state.open_reads() {
            return Ok(CanRead);
        }
        let from_query = query_token(parts);
        role(state, bearer(parts).or(from_query.as_deref())).map(|_| CanRead)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn query_pairs_are_percent_decoded() {
        assert_eq!(
            form_pairs("robots=leader%2Camigo-1&rate_hz=5&x=a+b&bad=%zz&t=%4"),
            [("robots", "leader,amigo-1"), ("rate_hz", "5"), ("x", "a b"), ("bad", "%zz"), ("t", "%4")]
                .map(|(k, v)| (k.to_owned(), v.to_owned()))
        );
    }

    #[test]
    fn tokens_compare_whole() {
        assert!(same(b"abcdef0123456789", b"abcdef0123456789"));
        assert!(!same(b"abcdef0123456789", b"abcdef012345678"));
        assert!(!same(b"abcdef012345678", b"abcdef0123456789"));
        assert!(!same(b"abcdef0123456789", b"abcdef012345678x"));
        // The token repeated is not the token (the guess is compared against it cyclically).
        assert!(!same(b"abcdef0123456789abcdef0123456789", b"abcdef0123456789"));
        assert!(!same(b"", b"abcdef0123456789"));
        assert!(!same(b"", b""));
    }
}
