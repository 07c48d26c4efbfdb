//! Who may do what: mutating requests need `Authorization: Bearer <token>`; read-only ones need it
//! too unless `api.open_reads` (the default on loopback). A browser cannot set headers on a
//! WebSocket, so the stream also takes the token as `?token=`.

use axum::extract::FromRequestParts;
use axum::http::request::Parts;
use rand::RngCore;

use super::error::ApiError;
use super::ApiState;

/// The environment variable a token can come from when the config has none.
pub const TOKEN_ENV: &str = "FLEETLOC_TOKEN";
/// Shortest token accepted from config or the environment.
pub const MIN_TOKEN_LEN: usize = 16;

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

/// Compares without an early exit, so the time taken does not tell how much of a guess was right.
fn same(a: &[u8], b: &[u8]) -> bool {
    a.len() == b.len() && a.iter().zip(b).fold(0u8, |acc, (x, y)| acc | (x ^ y)) == 0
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

fn check(state: &ApiState, given: Option<&str>) -> Result<(), ApiError> {
    match given {
        None => Err(ApiError::unauthorized("this request needs `Authorization: Bearer <token>`")),
        Some(t) if same(t.as_bytes(), state.token().as_bytes()) => Ok(()),
        Some(_) => Err(ApiError::unauthorized("wrong token")),
    }
}

/// Proof that a mutating request carried the token.
pub struct Authorized;

impl FromRequestParts<ApiState> for Authorized {
    type Rejection = ApiError;

    async fn from_request_parts(parts: &mut Parts, state: &ApiState) -> Result<Self, ApiError> {
        check(state, bearer(parts)).map(|_| Authorized)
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
        check(state, bearer(parts).or(from_query.as_deref())).map(|_| CanRead)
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
        assert!(!same(b"abcdef0123456789", b"abcdef012345678x"));
    }
}
