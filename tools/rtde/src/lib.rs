//! # isochron-rtde: Universal Robots' RTDE, both sides
//!
//! RTDE (Real-Time Data Exchange, TCP 30004) is how a PC streams a UR controller's state at up
//! to 500 Hz and writes its input registers. No published Rust crate speaks it, so this one
//! does, protocol version 2:
//! - [`protocol`]: packets, payloads, field types and values, with errors instead of panics
//!   for every malformed input;
//! - [`fields`]: the standard field names and types, and the robot/safety/runtime codes;
//! - [`client`]: a client (negotiation, recipes, start/pause, data both ways, text messages);
//! - [`server`]: the controller side, which `ur5e-sim --rtde` serves so that the chain can run
//!   over the robot's own protocol without a robot;
//! - [`servo`]: the URScript servo program (`servoj` on targets in input registers, with a
//!   handshake counter) and its register protocol;
//! - [`secondary`]: uploading URScript on port 30002, and the simulator's listener for it;
//! - [`dashboard`]: the dashboard server's line protocol (port 29999), client and listener;
//! - [`bridge`]: `isochron-rtde bridge`, which makes a UR robot (or `ur5e-sim --rtde`) the
//!   robot isochrond drives: RTDE outputs → `robot/state`, `robot/target` → the servo program.

#![warn(missing_docs)]

pub mod bridge;
pub mod client;
pub mod dashboard;
pub mod fields;
mod listener;
pub mod protocol;
pub mod secondary;
pub mod server;
pub mod servo;

pub use client::{Client, DataPackage, RtdeError};
pub use protocol::{FieldType, Recipe, Value};
pub use server::{InputRegisters, RobotSnapshot, Server, Shared};

#[cfg(test)]
mod loopback {
    //! Client against server over loopback: handshake, recipes, rate, inputs, malformed bytes.

    use std::sync::Arc;
    use std::time::{Duration, Instant};

    use super::*;

    fn server() -> (Server, Arc<Shared>, String) {
        let shared = Arc::new(Shared::default());
        shared.update_snapshot(|s| s.actual_q = [0.1, -1.2, 1.3, -1.7, -1.57, 0.0]);
        let server = Server::start("127.0.0.1:0", shared.clone()).unwrap();
        let addr = server.local_addr().to_string();
        (server, shared, addr)
    }

    fn connect(addr: &str) -> Client {
        Client::connect(addr, Duration::from_secs(2)).unwrap()
    }

    /// States published in bursts (a simulation that ran late), 2 ms apart on the robot's
    /// clock: at 500 Hz each goes out once, in order; at 125 Hz every fourth.
    #[test]
    fn every_published_state_goes_out_once_on_the_frequency_grid() {
        for (hz, every) in [(500.0, 1), (125.0, 4)] {
            let (_server, shared, addr) = server();
            let mut c = connect(&addr);
            c.setup_outputs(&["timestamp"], hz).unwrap();
            c.start().unwrap();
            let stamp = |p: DataPackage| p.values[0].as_f64().unwrap();
            // Before any state: the snapshot as it is.
            assert_eq!(stamp(c.receive().unwrap()), 0.0);
            let feeder = {
                let shared = shared.clone();
                std::thread::spawn(move || {
                    for burst in 0..40 {
                        for k in 0..10 {
                            shared.publish_snapshot(|s| s.timestamp = 0.002 * (10 * burst + k + 1) as f64);
                        }
                        std::thread::sleep(Duration::from_millis(20));
                    }
                })
            };
            let mut seen = Vec::new();
            while seen.len() < 400 / every {
                let t = stamp(c.receive().unwrap());
                if t > 0.0 {
                    seen.push((t / 0.002).round() as usize);
                }
            }
            feeder.join().unwrap();
            let first = seen[0];
            let expected: Vec<usize> = (0..seen.len()).map(|k| first + k * every).collect();
            assert_eq!(seen, expected, "{hz} Hz");
        }
    }

    #[test]
    fn handshake_recipe_errors_and_a_500_hz_stream() {
        let (_server, shared, addr) = server();
        let mut c = connect(&addr);
        assert_eq!(c.controller_version().unwrap().major, 5);
        let err = c.setup_outputs(&["timestamp", "actual_joy", "actual_q", "nonsense"], 500.0).unwrap_err();
        assert!(matches!(&err, RtdeError::NotFound { names, .. } if names == &["actual_joy", "nonsense"]), "{err}");
        let err = c.setup_outputs(&["actual_q"], 1000.0).unwrap_err();
        assert!(err.to_string().contains("outside (0, 500]"), "the controller's text says why: {err}");
        let recipe = c.setup_outputs(&["timestamp", "actual_q", "robot_mode", "safety_mode"], 500.0).unwrap();
        assert_eq!(recipe.types, [FieldType::Double, FieldType::Vector6d, FieldType::Int32, FieldType::Int32]);
        c.start().unwrap();
        let first = c.receive().unwrap();
        assert_eq!(first.values[1].as_vector6d().unwrap()[1], -1.2);
        shared.update_snapshot(|s| s.actual_q[0] = 0.7);
        let t0 = Instant::now();
        let mut n = 0;
        let mut last_q0 = 0.0;
        while t0.elapsed() < Duration::from_secs(1) {
            last_q0 = c.receive().unwrap().values[1].as_vector6d().unwrap()[0];
            n += 1;
        }
        assert!((470..=510).contains(&n), "{n} packages in 1 s at 500 Hz");
        assert_eq!(last_q0, 0.7, "the stream shows the latest snapshot");
        c.pause().unwrap();
    }

    #[test]
    fn inputs_belong_to_one_client_until_it_goes() {
        let (_server, shared, addr) = server();
        let mut a = connect(&addr);
        let names = ["input_double_register_24", "input_int_register_24", "input_bit_register_64"];
        let recipe = a.setup_inputs(&names).unwrap();
        let mut b = connect(&addr);
        let err = b.setup_inputs(&["input_double_register_24", "input_double_register_25"]).unwrap_err();
        assert!(matches!(&err, RtdeError::InUse { names, .. } if names == &["input_double_register_24"]), "{err}");
        assert!(b.setup_inputs(&["input_double_register_25"]).is_ok(), "others stay free");
        a.send_inputs(&recipe, &[Value::Double(1.25), Value::Int32(-3), Value::Bool(true)]).unwrap();
        let deadline = Instant::now() + Duration::from_secs(2);
        while shared.inputs().packages == 0 && Instant::now() < deadline {
            std::thread::sleep(Duration::from_millis(2));
        }
        let i = shared.inputs();
        assert_eq!((i.double[24], i.int[24], i.bits >> 64 & 1), (1.25, -3, 1));
        // Inputs read back as outputs, as on a controller.
        let mut reader = connect(&addr);
        reader.setup_outputs(&["input_double_register_24"], 100.0).unwrap();
        reader.start().unwrap();
        assert_eq!(reader.receive().unwrap().values[0], Value::Double(1.25));
        drop(a);
        let deadline = Instant::now() + Duration::from_secs(2);
        while shared.input_held("input_double_register_24") && Instant::now() < deadline {
            std::thread::sleep(Duration::from_millis(5));
        }
        assert!(b.setup_inputs(&["input_double_register_24"]).is_ok(), "freed when its holder disconnects");
    }

    /// A server that accepts the protocol version, then answers every later request with
    /// `reply`.
    fn hostile_server(reply: Vec<u8>) -> String {
        use std::io::{Read, Write};
        let l = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
        let addr = l.local_addr().unwrap().to_string();
        std::thread::spawn(move || {
            let (mut s, _) = l.accept().unwrap();
            let mut buf = [0u8; 64];
            let _ = s.read(&mut buf);
            let mut ok = vec![];
            protocol::Reply::ProtocolVersion { accepted: true }.encode(&mut ok).unwrap();
            let _ = s.write_all(&ok);
            while s.read(&mut buf).is_ok_and(|n| n > 0) {
                let _ = s.write_all(&reply);
            }
        });
        addr
    }

    #[test]
    fn a_malformed_controller_is_an_error_not_a_panic() {
        let mut short_version = vec![0, 18, b'v'];
        short_version.extend([0u8; 15]);
        let err = connect(&hostile_server(short_version)).controller_version().unwrap_err();
        assert!(err.to_string().contains("controller version: payload of 15 bytes, expected 16"), "{err}");
        let err = connect(&hostile_server(vec![0, 1, b'U'])).controller_version().unwrap_err();
        assert!(err.to_string().contains("below the 3-byte header"), "{err}");
        // A recipe answer naming a type RTDE does not have.
        let mut bad_type = vec![];
        protocol::Reply::SetupOutputs { recipe: 1, types: vec!["DOUBLE6".into()] }.encode(&mut bad_type).unwrap();
        let err = connect(&hostile_server(bad_type)).setup_outputs(&["timestamp"], 10.0).unwrap_err();
        assert!(err.to_string().contains("unknown field type 'DOUBLE6'"), "{err}");
        let mut rng = fastrand::Rng::with_seed(5);
        for _ in 0..10 {
            let junk: Vec<u8> = (0..rng.usize(1..100)).map(|_| rng.u8(..)).collect();
            let mut c = Client::connect(hostile_server(junk).as_str(), Duration::from_millis(100)).unwrap();
            let _ = c.controller_version();
            let _ = c.setup_outputs(&["actual_q"], 125.0);
        }
    }

    #[test]
    fn malformed_bytes_get_an_error_text_or_a_closed_connection_and_the_server_serves_on() {
        let (_server, _shared, addr) = server();
        let mut c = connect(&addr);
        // An unknown packet type: an error text, the connection stays usable.
        c.send_raw(&[0, 4, b'X', 0]).unwrap();
        // A truncated protocol request, framed: an error text too.
        c.send_raw(&[0, 4, b'V', 2]).unwrap();
        assert_eq!(c.controller_version().unwrap().major, 5);
        let texts: Vec<String> = c.messages().into_iter().map(|m| m.message).collect();
        assert!(texts.iter().any(|t| t.contains("unknown packet type 0x58")), "{texts:?}");
        assert!(texts.iter().any(|t| t.contains("payload of 1 bytes, expected 2")), "{texts:?}");
        // A size below the header cannot be framed: the connection is closed, with a reason.
        c.send_raw(&[0, 1, b'V']).unwrap();
        let err = c.controller_version().unwrap_err();
        assert!(
            matches!(&err, RtdeError::Closed { last: Some(m), .. } if m.contains("below the 3-byte header")),
            "{err}"
        );
        // Random garbage from another client does not disturb a third.
        let mut rng = fastrand::Rng::with_seed(3);
        for _ in 0..20 {
            let mut g = connect(&addr);
            let junk: Vec<u8> = (0..rng.usize(1..200)).map(|_| rng.u8(..)).collect();
            let _ = g.send_raw(&junk);
        }
        let mut d = connect(&addr);
        d.setup_outputs(&["actual_q"], 125.0).unwrap();
        d.start().unwrap();
        assert!(d.receive().is_ok());
    }
}
