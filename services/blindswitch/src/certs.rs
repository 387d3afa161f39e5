//! `blindswitch certs`: the certificates of a secured rig.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context};
use blindswitch_bus::access::{self, IDENTITIES};
use rcgen::{
    BasicConstraints, CertificateParams, DnType, ExtendedKeyUsagePurpose, IsCa, Issuer, KeyPair,
    KeyUsagePurpose,
};

/// Make the certificates of a secured rig: a CA and one certificate per identity.
///
/// Every session on a secured bus presents the certificate of its identity (its common name is
/// the identity), and the hub allows each identity only what the access table in
/// crates/bus/src/access.rs lists: only the policy (and the demonstrations' teacher) may
/// command the hand, only the supervisor may reset the world and start policies, the viewer
/// may only read. Copy `ca.pem` and an identity's `.pem` and `.key` to the machine that runs
/// it (e.g. the policy host); keep `ca.key` on the rig machine only.
///
/// Examples:
///   blindswitch certs init --dir tls
///   blindswitch certs init --dir tls --hub-host rig.lab.example --hub-host 198.18.0.1
///   blindswitch certs list
#[derive(Debug, clap::Args)]
#[command(verbatim_doc_comment)]
pub struct CertsArgs {
    #[command(subcommand)]
    command: CertsCommand,
}

#[derive(Debug, clap::Subcommand)]
enum CertsCommand {
    /// Make a CA and one certificate per identity into a folder.
    Init {
        /// The folder (created if missing).
        #[arg(long, default_value = "tls")]
        dir: PathBuf,
        /// A name or address sessions dial the hub by, beyond localhost and 127.0.0.1
        /// (repeatable); the hub's certificate must name it.
        #[arg(long = "hub-host")]
        hub_hosts: Vec<String>,
        /// Replace certificates already in the folder (the old CA stops being trusted).
        #[arg(long)]
        force: bool,
    },
    /// The identities and what each may do.
    List,
}

pub fn certs(args: CertsArgs) -> anyhow::Result<()> {
    match args.command {
        CertsCommand::Init { dir, hub_hosts, force } => {
            let written = init(&dir, &hub_hosts, force)?;
            println!("certs: a CA and {} certificates in {}", written - 1, dir.display());
            println!("  ca.pem (trust), ca.key (keep on the rig machine), <identity>.pem + .key:");
            for id in IDENTITIES {
                println!("  {:<11} {}", id.name, id.role);
            }
            println!(
                "secure a profile with [zenoh.tls] dir = {:?} (see deploy/rigs/sim-secure.toml)",
                dir.display()
            );
            Ok(())
        }
        CertsCommand::List => {
            for id in IDENTITIES {
                let topics: Vec<String> = id.publishes.iter().map(|t| t.path()).collect();
                let serves: Vec<&str> = id.serves.iter().map(|q| q.path()).collect();
                let asks: Vec<&str> = id.asks.iter().map(|q| q.path()).collect();
                println!("{:<11} {}", id.name, id.role);
                for (what, list) in [
                    ("publishes", topics.join(", ")),
                    ("serves", serves.join(", ")),
                    ("asks", asks.join(", ")),
                ] {
                    if !list.is_empty() {
                        println!("{:<11}   {what}: {list}", "");
                    }
                }
            }
            println!("every identity may also subscribe to every topic, watch liveliness and ask counters");
            Ok(())
        }
    }
}

/// Writes `ca.pem`, `ca.key` and `<identity>.pem` / `.key` for every identity; returns how
/// many certificates it wrote.
pub fn init(dir: &Path, hub_hosts: &[String], force: bool) -> anyhow::Result<usize> {
    let ca_path = dir.join("ca.pem");
    if ca_path.exists() && !force {
        bail!("{} exists: pass --force to replace the rig's CA and every certificate", ca_path.display());
    }
    std::fs::create_dir_all(dir).with_context(|| format!("create {}", dir.display()))?;

    let mut ca_params = CertificateParams::new(Vec::<String>::new()).context("CA parameters")?;
    ca_params.is_ca = IsCa::Ca(BasicConstraints::Constrained(0));
    ca_params.distinguished_name.push(DnType::CommonName, "blindswitch rig CA");
    ca_params.key_usages =
        vec![KeyUsagePurpose::KeyCertSign, KeyUsagePurpose::CrlSign, KeyUsagePurpose::DigitalSignature];
    let ca_key = KeyPair::generate().context("generate the CA key")?;
    let ca_cert = ca_params.self_signed(&ca_key).context("sign the CA")?;
    write(dir, "ca.pem", &ca_cert.pem(), false)?;
    write(dir, "ca.key", &ca_key.serialize_pem(), true)?;
    let issuer = Issuer::new(ca_params, ca_key);

    let mut written = 1;
    for id in IDENTITIES {
        // Only the hub is dialled, so only its certificate names hosts; the others are told
        // apart by their common name, which the hub's access control reads.
        let names: Vec<String> = if id.name == access::HUB {
            let mut names = vec!["localhost".to_owned(), "127.0.0.1".to_owned()];
            names.extend(hub_hosts.iter().cloned());
            names
        } else {
            Vec::new()
        };
        let mut params = CertificateParams::new(names.clone())
            .with_context(|| format!("hub host names {names:?}: not DNS names or IP addresses"))?;
        params.distinguished_name.push(DnType::CommonName, id.name);
        params.use_authority_key_identifier_extension = true;
        params.key_usages = vec![KeyUsagePurpose::DigitalSignature];
        params.extended_key_usages =
            vec![ExtendedKeyUsagePurpose::ServerAuth, ExtendedKeyUsagePurpose::ClientAuth];
        let key = KeyPair::generate().with_context(|| format!("generate the key of {}", id.name))?;
        let cert = params
            .signed_by(&key, &issuer)
            .with_context(|| format!("sign the certificate of {}", id.name))?;
        write(dir, &format!("{}.pem", id.name), &cert.pem(), false)?;
        write(dir, &format!("{}.key", id.name), &key.serialize_pem(), true)?;
        written += 1;
    }
    Ok(written)
}

fn write(dir: &Path, name: &str, text: &str, secret: bool) -> anyhow::Result<()> {
    let path = dir.join(name);
    std::fs::write(&path, text).with_context(|| format!("write {}", path.display()))?;
    if secret {
        use std::os::unix::fs::PermissionsExt;
        std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o600))
            .with_context(|| format!("make {} readable by its owner only", path.display()))?;
    }
    Ok(())
}
