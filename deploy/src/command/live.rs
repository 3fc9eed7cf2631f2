//! `wmr live`: serves a running stack to Foxglove (see `crate::live`, built with the
//! `live` cargo feature); without the feature, says how to build it.

use crate::cli::LiveArgs;
use anyhow::Result;
use std::process::ExitCode;

pub use crate::launch::live_view::BUILD_HINT;

/// Runs `wmr live`.
#[cfg(feature = "live")]
pub fn run(args: &LiveArgs) -> Result<ExitCode> {
    use crate::record::SceneSetup;
    use anyhow::Context;
    let scene = match &args.scene {
        Some(path) => {
            let text = std::fs::read_to_string(path)
                .with_context(|| format!("--scene {}", path.display()))?;
            serde_json::from_str::<SceneSetup>(&text)
                .map_err(|e| anyhow::anyhow!("--scene {}: {e}", path.display()))?
        }
        None => SceneSetup::new(&shared_types::params::Params::default(), None),
    };
    let opts = crate::live::LiveOptions {
        stack: args.stack.clone(),
        bind: args.bind,
        rate: args.rate,
        allow_commands: args.allow_commands,
        scene,
    };
    let loopback = args.bind.ip().is_loopback();
    crate::live::serve(&opts, |addr| {
        crate::outln!(
            "wmr live: serving stack '{}' on ws://{addr} (Foxglove: Open connection, Foxglove WebSocket); commands {}",
            args.stack,
            if args.allow_commands {
                "allowed"
            } else {
                "off"
            }
        );
        if !loopback {
            crate::outln!(
                "wmr live: warning: listening beyond loopback on {addr}; anyone who reaches it sees the stack{}",
                if args.allow_commands {
                    " and can steer it"
                } else {
                    ""
                }
            );
        }
    })?;
    Ok(ExitCode::SUCCESS)
}

/// Runs `wmr live`: without the `live` feature, a one-line error (exit 2).
#[cfg(not(feature = "live"))]
pub fn run(_args: &LiveArgs) -> Result<ExitCode> {
    anyhow::bail!("live: {BUILD_HINT}")
}

#[cfg(test)]
mod tests {
    #[cfg(not(feature = "live"))]
    #[test]
    fn without_the_feature_wmr_live_says_how_to_build_it() {
        let args = crate::cli::LiveArgs {
            stack: "main".into(),
            bind: "127.0.0.1:8765".parse().unwrap(),
            rate: 50.0,
            allow_commands: false,
            scene: None,
        };
        let e = super::run(&args).unwrap_err().to_string();
        assert!(e.contains("--features deploy/live"), "{e}");
        assert!(!e.contains('\n'));
        // `wmr run --live` refuses before anything starts.
        let e = crate::launch::live_view::check_available()
            .unwrap_err()
            .to_string();
        assert!(
            e.starts_with("--live: ") && e.contains("--features deploy/live"),
            "{e}"
        );
    }

    #[cfg(feature = "live")]
    #[test]
    fn a_bad_scene_file_is_one_line_naming_it() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("scene.json");
        std::fs::write(&path, "{\"body_length\": 1}").unwrap();
        let args = crate::cli::LiveArgs {
            stack: "main".into(),
            bind: "127.0.0.1:8765".parse().unwrap(),
            rate: 50.0,
            allow_commands: false,
            scene: Some(path.clone()),
        };
        let e = super::run(&args).unwrap_err().to_string();
        assert!(e.starts_with(&format!("--scene {}", path.display())), "{e}");
        assert!(!e.contains('\n'), "{e}");
    }
}
