//! `ground annotate`: the annotated windows of a recording.

use super::*;
use anyhow::Result;
use clap::Subcommand;
use std::path::PathBuf;

#[derive(Debug, clap::Args)]
pub struct Args {
    recording: PathBuf,
    /// Rewrite a damaged recording (cut off, or with an unreadable chunk) keeping every
    /// readable chunk; the original is kept as FILE.bak and the damage stays in the metadata.
    #[arg(long)]
    repair: bool,
    #[command(subcommand)]
    action: AnnotateAction,
}

#[derive(Debug, Subcommand)]
enum AnnotateAction {
    /// The windows, sorted by start.
    List {
        #[arg(long)]
        json: bool,
    },
    #[command(flatten)]
    Edit(ground::annotate::Edit),
}

pub fn run(a: Args) -> Result<()> {
    use ground::annotate::apply;
    let edit = match a.action {
        AnnotateAction::List { json } => {
            let l = load(&a.recording)?;
            let all: std::collections::BTreeMap<String, Vec<ground::review::WindowInfo>> = l
                .vehicles
                .iter()
                .map(|(v, d)| (v.clone(), ground::review::windows(d)))
                .collect();
            if json {
                println!("{}", serde_json::to_string_pretty(&all)?);
            } else {
                for (v, ws) in &all {
                    println!("vehicle {v} (seconds from the recording start):");
                    print!("{}", ground::review::format_windows(ws));
                }
            }
            return Ok(());
        }
        AnnotateAction::Edit(edit) => edit,
    };
    let r = apply(&a.recording, &edit, a.repair)?;
    if let (Some(d), Some(b)) = (&r.repaired, &r.backup) {
        eprintln!("repaired: {d}; the original is kept as {b}");
    }
    for id in &r.removed {
        eprintln!("removed window #{id}");
    }
    for id in &r.added {
        eprintln!("added window #{id}");
    }
    for (v, ws) in &r.windows {
        println!("vehicle {v} (seconds from the recording start):");
        print!("{}", ground::review::format_windows(ws));
    }
    eprintln!(
        "{} rewritten and checked: {} messages",
        a.recording.display(),
        r.messages
    );
    Ok(())
}
