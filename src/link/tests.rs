use super::connection::*;
use super::*;
use crate::link::transport::Transport;
use crate::protocol::dialect::{HEARTBEAT_DATA, MavMessage};
use crate::protocol::dialect::{SET_ATTITUDE_TARGET_DATA, SET_POSITION_TARGET_LOCAL_NED_DATA};

#[test]
fn a_setpoint_offered_as_a_plain_message_is_refused_and_never_sent() {
    let (mut vehicle, ours) = Transport::in_process_pair();
    let mut link = Link::over(LinkConfig::new(Address::Sim), ours, None).unwrap();
    for setpoint in [
        MavMessage::SET_ATTITUDE_TARGET(SET_ATTITUDE_TARGET_DATA::default()),
        MavMessage::SET_POSITION_TARGET_LOCAL_NED(SET_POSITION_TARGET_LOCAL_NED_DATA::default()),
    ] {
        assert!(matches!(
            link.send(&setpoint),
            Err(LinkError::Unapproved(_))
        ));
    }
    assert!(vehicle.try_recv().is_none(), "nothing reached the vehicle");
    assert_eq!(link.stats().frames_out, 0);
    link.send(&MavMessage::HEARTBEAT(HEARTBEAT_DATA::default()))
        .unwrap();
    assert!(vehicle.try_recv().is_some(), "other messages go out");
}

/// With a key, the daemon drops and counts every frame that is not signed with it.
#[tokio::test]
async fn with_signing_unsigned_frames_are_dropped_and_counted() {
    use crate::link::{Signer, encode};
    use mavlink::{MavHeader, MavlinkVersion};
    let key = [7u8; 32];
    let (vehicle, ours) = Transport::in_process_pair();
    let mut config = LinkConfig::new(Address::Sim);
    config.signing_key = Some(key);
    let mut link = Link::over(config, ours, None).unwrap();
    let header = MavHeader {
        system_id: 1,
        component_id: 1,
        sequence: 0,
    };
    let heartbeat = MavMessage::HEARTBEAT(HEARTBEAT_DATA::default());
    let wait = std::time::Duration::from_millis(200);
    let now = tokio::time::Instant::now();
    assert!(vehicle.try_send(encode(MavlinkVersion::V2, header, &heartbeat)));
    assert!(link.recv(wait, now).await.unwrap().is_empty());
    assert!(vehicle.try_send(Signer::new([8u8; 32], 0, false).encode(header, &heartbeat)));
    assert!(
        link.recv(wait, now).await.unwrap().is_empty(),
        "another key is no key"
    );
    let stats = link.stats();
    assert_eq!(
        (stats.unsigned_dropped, stats.bad_signature_dropped),
        (1, 1)
    );
    assert_eq!(stats.dropped_from, Some((1, 1)));
    assert!(vehicle.try_send(Signer::new(key, 0, false).encode(header, &heartbeat)));
    assert_eq!(
        link.recv(wait, now).await.unwrap().len(),
        1,
        "a signed frame gets in"
    );
    let stats = link.stats();
    assert_eq!(
        (stats.unsigned_dropped, stats.bad_signature_dropped),
        (1, 1)
    );
}

/// The transports on real sockets.
mod transport {
    use crate::link::transport::*;
    use std::time::Duration;
    use tokio::time::timeout;

    const WAIT: Duration = Duration::from_secs(2);

    /// A dropped UDP transport lets its socket go even if nothing ever arrives again, so a
    /// reopened link (or the next command) can bind the port.
    #[tokio::test]
    async fn a_dropped_udp_transport_frees_its_port() {
        let address: crate::link::Address = "udpin:127.0.0.1:0".parse().unwrap();
        let transport = Transport::open(&address).await.unwrap();
        let port = transport.local_addr().unwrap().port();
        drop(transport);
        let rebound = timeout(WAIT, async {
            loop {
                if let Ok(socket) = tokio::net::UdpSocket::bind(("127.0.0.1", port)).await {
                    return socket;
                }
                tokio::task::yield_now().await;
            }
        })
        .await;
        assert!(
            rebound.is_ok(),
            "port {port} still held after the transport was dropped"
        );
    }

    #[tokio::test]
    async fn udpin_answers_whoever_sent_to_it() {
        let mut server = Transport::open(&"udpin:127.0.0.1:0".parse().unwrap())
            .await
            .unwrap();
        let port = server.local_addr().unwrap().port();
        let mut client = Transport::open(&format!("udpout:127.0.0.1:{port}").parse().unwrap())
            .await
            .unwrap();
        assert!(client.try_send(b"hello".to_vec()));
        let chunk = timeout(WAIT, server.recv()).await.unwrap().unwrap();
        assert_eq!(chunk.bytes, b"hello");
        assert!(chunk.datagram);
        assert!(server.try_send(b"back".to_vec()));
        assert_eq!(
            timeout(WAIT, client.recv()).await.unwrap().unwrap().bytes,
            b"back"
        );
    }

    #[tokio::test]
    async fn tcp_carries_a_byte_stream_both_ways() {
        let mut server = Transport::open(&"tcpin:127.0.0.1:0".parse().unwrap())
            .await
            .unwrap();
        let port = server.local_addr().unwrap().port();
        let mut client = Transport::open(&format!("tcpout:127.0.0.1:{port}").parse().unwrap())
            .await
            .unwrap();
        assert!(client.try_send(b"ping".to_vec()));
        let chunk = timeout(WAIT, server.recv()).await.unwrap().unwrap();
        assert_eq!(chunk.bytes, b"ping");
        assert!(!chunk.datagram);
        assert!(server.try_send(b"pong".to_vec()));
        assert_eq!(
            timeout(WAIT, client.recv()).await.unwrap().unwrap().bytes,
            b"pong"
        );
    }

    /// The reader's turns, which the watchdog watches: they go on while it waits for
    /// bytes, stop while nobody drains what it read, and go on once someone does.
    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn a_reader_turns_while_it_waits_and_stalls_while_nobody_drains_it() {
        use std::sync::atomic::Ordering;
        let mut server = Transport::open(&"tcpin:127.0.0.1:0".parse().unwrap())
            .await
            .unwrap();
        let turns = server.reader_turns().unwrap();
        let turned_past = |n: u64| {
            let turns = turns.clone();
            timeout(WAIT, async move {
                while turns.load(Ordering::Relaxed) <= n {
                    tokio::time::sleep(Duration::from_millis(10)).await;
                }
            })
        };
        assert!(turned_past(2).await.is_ok(), "no client yet: still turning");
        // A client sends far more than the queue holds (TCP loses nothing, so the reader
        // must end up waiting on the full queue).
        let port = server.local_addr().unwrap().port();
        std::thread::spawn(move || {
            let mut client = std::net::TcpStream::connect(("127.0.0.1", port)).unwrap();
            let block = vec![0u8; 4096];
            while std::io::Write::write_all(&mut client, &block).is_ok() {}
        });
        let stalled_at = timeout(Duration::from_secs(20), async {
            loop {
                let before = turns.load(Ordering::Relaxed);
                // Three reader ticks: a reader that can turn, does.
                tokio::time::sleep(Duration::from_millis(300)).await;
                if turns.load(Ordering::Relaxed) == before {
                    return before;
                }
            }
        })
        .await
        .expect("the reader kept turning with its queue full");
        for _ in 0..CHANNEL_CAPACITY {
            server.recv().await.unwrap();
        }
        assert!(
            turned_past(stalled_at).await.is_ok(),
            "drained: turning again"
        );
    }

    #[tokio::test]
    async fn a_missing_serial_port_is_named_in_the_error() {
        let error = Transport::open(&"serial:/dev/does-not-exist:57600".parse().unwrap())
            .await
            .unwrap_err();
        assert!(error.to_string().contains("/dev/does-not-exist"), "{error}");
    }

    #[tokio::test]
    async fn in_process_pair_is_back_to_back() {
        let (a, mut b) = Transport::in_process_pair();
        assert!(a.try_send(vec![1, 2, 3]));
        assert_eq!(
            timeout(WAIT, b.recv()).await.unwrap().unwrap().bytes,
            vec![1, 2, 3]
        );
    }
}
