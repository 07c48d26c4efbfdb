//! Byte streams to devices, one way for every driver: TCP (`tcp://host:port`) or a serial line
//! (`serial:///dev/ttyUSB0?baud=9600`, tokio-serial), behind one trait object.

use std::time::Duration;

use tokio::io::{AsyncRead, AsyncWrite};

/// A byte stream to a device: a TCP connection, a serial line, or (in tests) a pipe or a pty.
pub trait Transport: AsyncRead + AsyncWrite + Unpin + Send {}
impl<T: AsyncRead + AsyncWrite + Unpin + Send> Transport for T {}

/// Why a stream could not be opened.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum OpenError {
    /// Neither `tcp://host:port` nor a serial address.
    #[error("not a tcp:// or serial:// address")]
    Address,
    #[error("{0}")]
    Io(String),
}

/// Opens `address`: a TCP connection (within `connect_timeout`, Nagle off: devices answer short
/// messages) or a serial line at the address's baud rate.
pub async fn open(address: &str, connect_timeout: Duration) -> Result<Box<dyn Transport>, OpenError> {
    let io = |e: std::io::Error| OpenError::Io(e.to_string());
    if let Some(addr) = address.strip_prefix("tcp://") {
        let stream = tokio::time::timeout(connect_timeout, tokio::net::TcpStream::connect(addr))
            .await
            .map_err(|_| OpenError::Io("connect timed out".into()))?
            .map_err(io)?;
        stream.set_nodelay(true).map_err(io)?;
        return Ok(Box::new(stream));
    }
    let (path, baud) = crate::config::parse_serial_address(address).ok_or(OpenError::Address)?;
    use tokio_serial::SerialPortBuilderExt;
    let port = tokio_serial::new(path, baud).open_native_async().map_err(|e| OpenError::Io(e.to_string()))?;
    Ok(Box::new(port))
}
