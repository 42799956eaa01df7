//! Connection addresses: the one syntax every command takes, parsed into a typed value whose
//! `Display` prints the canonical form back.

use std::fmt;
use std::net::{SocketAddr, ToSocketAddrs};
use std::str::FromStr;

/// Where the MAVLink bytes go.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Address {
    /// Bind a UDP port and talk to whoever sends to it (`udpin:HOST:PORT`; `udp:` too,
    /// as pymavlink and MAVProxy read it).
    UdpIn(SocketAddr),
    /// Send to a UDP address from an ephemeral port (`udpout:HOST:PORT`).
    UdpOut(SocketAddr),
    /// Listen for TCP connections (`tcpin:HOST:PORT`).
    TcpIn(SocketAddr),
    /// Connect to a TCP server (`tcpout:HOST:PORT`; `tcp:` too).
    TcpOut(SocketAddr),
    /// A serial port (`serial:/dev/ttyACM0:921600`).
    Serial { path: String, baud: u32 },
    /// The in-process built-in SITL (`sim`).
    Sim,
}

/// Why an address string was refused.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error(
    "bad address {input:?}: {reason}. Use udpin:HOST:PORT, udpout:HOST:PORT, tcpin:HOST:PORT, \
     tcpout:HOST:PORT, serial:PORT:BAUD or sim (e.g. udp:0.0.0.0:14540, serial:/dev/ttyACM0:921600)"
)]
pub struct AddressError {
    pub input: String,
    pub reason: String,
}

impl FromStr for Address {
    type Err = AddressError;

    fn from_str(input: &str) -> Result<Self, Self::Err> {
        let fail = |reason: &str| AddressError {
            input: input.to_owned(),
            reason: reason.to_owned(),
        };
        let trimmed = input.trim();
        if trimmed == "sim" {
            return Ok(Self::Sim);
        }
        // MAVSDK-style URLs: udp://:14540, udpin://0.0.0.0:14540, serial:///dev/ttyACM0:921600.
        let (scheme, rest) = match trimmed.split_once("://") {
            Some((scheme, rest)) => (scheme, rest),
            None => trimmed
                .split_once(':')
                .ok_or_else(|| fail("no scheme before ':'"))?,
        };
        let socket = |rest: &str| -> Result<SocketAddr, AddressError> {
            let rest = if rest.starts_with(':') {
                format!("0.0.0.0{rest}")
            } else {
                rest.to_owned()
            };
            let (host, port) = rest
                .rsplit_once(':')
                .ok_or_else(|| fail("expected HOST:PORT"))?;
            port.parse::<u16>()
                .map_err(|_| fail(&format!("port {port:?} is not a number from 0 to 65535")))?;
            let host = host.trim_start_matches('[').trim_end_matches(']');
            let joined = if host.contains(':') {
                format!("[{host}]:{port}")
            } else {
                format!("{host}:{port}")
            };
            joined
                .to_socket_addrs()
                .map_err(|e| fail(&format!("cannot resolve {host:?}: {e}")))?
                .next()
                .ok_or_else(|| fail(&format!("{host:?} resolves to no address")))
        };
        match scheme {
            "udp" | "udpin" => Ok(Self::UdpIn(socket(rest)?)),
            "udpout" => Ok(Self::UdpOut(socket(rest)?)),
            "tcpin" => Ok(Self::TcpIn(socket(rest)?)),
            "tcp" | "tcpout" => Ok(Self::TcpOut(socket(rest)?)),
            "serial" => {
                let (path, baud) = rest
                    .rsplit_once(':')
                    .ok_or_else(|| fail("expected serial:PORT:BAUD"))?;
                let baud: u32 = baud
                    .parse()
                    .map_err(|_| fail(&format!("baud rate {baud:?} is not a number")))?;
                if path.is_empty() {
                    return Err(fail("the serial port path is empty"));
                }
                if baud == 0 {
                    return Err(fail("the baud rate must be above zero"));
                }
                Ok(Self::Serial {
                    path: path.to_owned(),
                    baud,
                })
            }
            other => Err(fail(&format!("unknown scheme {other:?}"))),
        }
    }
}

impl fmt::Display for Address {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::UdpIn(a) => write!(f, "udpin:{a}"),
            Self::UdpOut(a) => write!(f, "udpout:{a}"),
            Self::TcpIn(a) => write!(f, "tcpin:{a}"),
            Self::TcpOut(a) => write!(f, "tcpout:{a}"),
            Self::Serial { path, baud } => write!(f, "serial:{path}:{baud}"),
            Self::Sim => write!(f, "sim"),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn canonical_forms_print_back_the_same() {
        for text in [
            "udpin:0.0.0.0:14540",
            "udpout:127.0.0.1:14550",
            "tcpin:127.0.0.1:5760",
            "tcpout:10.0.0.2:5760",
            "serial:/dev/ttyACM0:921600",
            "udpin:[::1]:14540",
            "sim",
        ] {
            let address: Address = text.parse().unwrap();
            assert_eq!(address.to_string(), text);
            assert_eq!(address.to_string().parse::<Address>().unwrap(), address);
        }
    }

    #[test]
    fn udp_means_udpin_as_pymavlink_reads_it() {
        let address: Address = "udp:0.0.0.0:14540".parse().unwrap();
        assert_eq!(address.to_string(), "udpin:0.0.0.0:14540");
    }

    #[test]
    fn mavsdk_urls_are_accepted() {
        assert_eq!(
            "udp://:14540".parse::<Address>().unwrap().to_string(),
            "udpin:0.0.0.0:14540"
        );
        assert_eq!(
            "udpin://0.0.0.0:14540"
                .parse::<Address>()
                .unwrap()
                .to_string(),
            "udpin:0.0.0.0:14540"
        );
        assert_eq!(
            "tcp://127.0.0.1:5760"
                .parse::<Address>()
                .unwrap()
                .to_string(),
            "tcpout:127.0.0.1:5760"
        );
        assert_eq!(
            "serial:///dev/ttyACM0:921600".parse::<Address>().unwrap(),
            Address::Serial {
                path: "/dev/ttyACM0".into(),
                baud: 921_600
            }
        );
    }

    #[test]
    fn malformed_addresses_say_what_is_wrong_and_what_to_write() {
        for (text, hint) in [
            ("udp:127.0.0.1", "HOST:PORT"),
            ("udp:127.0.0.1:99999", "port"),
            ("serial:/dev/ttyUSB0:fast", "baud"),
            ("carrier-pigeon:1:2", "unknown scheme"),
            ("localhost", "no scheme"),
        ] {
            let message = text.parse::<Address>().unwrap_err().to_string();
            assert!(message.contains(hint), "{text}: {message}");
            assert!(message.contains("udpin:HOST:PORT"), "{message}");
        }
    }
}
