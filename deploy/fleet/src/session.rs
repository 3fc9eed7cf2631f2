//! The Zenoh session of a bridge or a fleet client: its config from a file (JSON5, as
//! Zenoh documents it) or the built-in one, with `--listen`/`--connect` on top.
//!
//! Built in, a bridge is a Zenoh peer listening on `tcp/127.0.0.1:7447` only and a
//! client a peer that listens nowhere and connects to that endpoint; neither scouts (no
//! multicast, no gossip: robots do not mesh with each other). So without a config
//! nothing leaves the host. A config file is taken as written (its mode, TLS, access control, scouting); the flags replace only its
//! endpoints.

use super::DEFAULT_PORT;
use anyhow::{Context, Result, anyhow};
use std::path::Path;
use zenoh::{Config, Session, Wait};

/// Which side of the link a session is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Side {
    /// `wmr bridge` on the robot PC.
    Bridge,
    /// `wmr fleet` on an operator's host.
    Client,
}

/// Checks an endpoint given on the command line (`<proto>/<address>`, a protocol this
/// build links: `tcp` or `tls`).
fn check_endpoint(flag: &str, e: &str) -> Result<()> {
    let proto = e.split_once('/').map(|(p, _)| p);
    match proto {
        Some("tcp" | "tls") if e.len() > 4 => Ok(()),
        _ => Err(anyhow!(
            "{flag} {e}: expected tcp/<host>:<port> or tls/<host>:<port>"
        )),
    }
}

fn json_list(items: &[String]) -> String {
    serde_json::to_string(items).unwrap_or_else(|_| "[]".into())
}

/// The session's config: `file` (or the built-in one for `side`), with `listen` and
/// `connect` replacing its endpoints where given.
pub fn config(
    side: Side,
    file: Option<&Path>,
    listen: &[String],
    connect: &[String],
) -> Result<Config> {
    for e in listen {
        check_endpoint("--listen", e)?;
    }
    for e in connect {
        check_endpoint("--connect", e)?;
    }
    let set = |c: &mut Config, key: &str, value: &str| {
        c.insert_json5(key, value)
            .map_err(|e| anyhow!("Zenoh config {key}: {e}"))
    };
    let mut c = match file {
        Some(path) => {
            if !path.is_file() {
                anyhow::bail!("--zenoh-config {}: no such file", path.display());
            }
            Config::from_file(path).map_err(|e| {
                anyhow!(
                    "--zenoh-config {}: {}",
                    path.display(),
                    e.to_string().replace('\n', " ")
                )
            })?
        }
        None => {
            let mut c = Config::default();
            set(&mut c, "mode", "\"peer\"")?;
            set(&mut c, "scouting/multicast/enabled", "false")?;
            set(&mut c, "scouting/gossip/enabled", "false")?;
            let local = vec![format!("tcp/127.0.0.1:{DEFAULT_PORT}")];
            let (l, k) = match side {
                Side::Bridge => (local, Vec::new()),
                Side::Client => (Vec::new(), local),
            };
            set(&mut c, "listen/endpoints", &json_list(&l))?;
            set(&mut c, "connect/endpoints", &json_list(&k))?;
            c
        }
    };
    if !listen.is_empty() {
        set(&mut c, "listen/endpoints", &json_list(listen))?;
    }
    if !connect.is_empty() {
        set(&mut c, "connect/endpoints", &json_list(connect))?;
    }
    Ok(c)
}

/// Opens the session (listening and connecting in the background; a peer that cannot
/// be reached yet is retried by Zenoh, forever).
pub fn open(c: Config) -> Result<Session> {
    zenoh::open(c)
        .wait()
        .map_err(|e| anyhow!("opening the Zenoh session: {e}"))
        .context("check the endpoints and the TLS files of the Zenoh config")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_built_in_configs_stay_on_loopback_and_flags_replace_endpoints() {
        let b = config(Side::Bridge, None, &[], &[]).unwrap();
        let listen = b.get_json("listen/endpoints").unwrap();
        assert!(listen.contains("tcp/127.0.0.1:7447"), "{listen}");
        assert_eq!(b.get_json("scouting/multicast/enabled").unwrap(), "false");
        let c = config(Side::Client, None, &[], &["tcp/10.0.0.1:7000".into()]).unwrap();
        let connect = c.get_json("connect/endpoints").unwrap();
        assert!(connect.contains("tcp/10.0.0.1:7000"), "{connect}");
        assert!(!connect.contains("127.0.0.1"), "{connect}");
        let e = config(Side::Client, None, &[], &["udp/1.2.3.4:5".into()]).unwrap_err();
        assert!(e.to_string().starts_with("--connect udp/1.2.3.4:5"), "{e}");
        let e = config(
            Side::Bridge,
            Some(Path::new("/nonexistent.json5")),
            &[],
            &[],
        )
        .unwrap_err();
        assert!(e.to_string().contains("no such file"), "{e}");
    }
}
