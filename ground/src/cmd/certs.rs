//! `ground certs`: the certificates and configurations of a secured link.

use anyhow::Result;
use std::path::PathBuf;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// The directory to write to.
    #[arg(long)]
    out: PathBuf,
    /// A name or address the router is reached by (repeatable; the first is what clients
    /// connect to).
    #[arg(long = "host", required = true)]
    hosts: Vec<String>,
    /// A vehicle id (repeatable): each gets its own credentials and may publish only under
    /// its own keys.
    #[arg(long = "vehicle", default_value = "car1")]
    vehicles: Vec<String>,
    #[arg(long, default_value = shared::keys::DEFAULT_PREFIX)]
    prefix: String,
    #[arg(long, default_value_t = 7447)]
    port: u16,
    /// Replace files already in --out.
    #[arg(long)]
    force: bool,
}

pub fn run(a: Args) -> Result<()> {
    let w = ground::certs::write(&ground::certs::CertsOptions {
        out: a.out,
        hosts: a.hosts,
        vehicles: a.vehicles,
        prefix: a.prefix,
        port: a.port,
        force: a.force,
    })?;
    for f in &w.files {
        println!("{f}");
    }
    eprintln!(
        "wrote the CA, the router's certificate, {} users and their configurations to {}:\n  \
         ground router --zenoh-config {dir}/router.json5\n  \
         onboard run ... --vehicle ID --zenoh-config {dir}/vehicle-ID.json5\n  \
         ground record ... --zenoh-config {dir}/ground.json5\n  \
         (a viewer: {dir}/viewer.json5). Keep ca-key.pem, router-key.pem, users.txt and the \
         client files private.",
        w.users.len(),
        w.dir,
        dir = w.dir
    );
    Ok(())
}
