//! `blindswitch graph`: the service graph of this build, drawn from the services' specs
//! (`registry::SPECS`), and the check of what a rig profile would leave unanswered.

use anyhow::bail;
use blindswitch_bus::spec::{gaps, mermaid};
use blindswitch_bus::RigProfile;

use blindswitch_rig::registry::{profile_with, SPECS};

/// Print the service graph (Mermaid: paste it into a Markdown file, GitHub and Foxglove's
/// Markdown panel draw it), or check a rig profile's services against it.
///
/// Solid edges are topics a service needs, dotted ones topics it takes when they are there,
/// thick ones the control queries (from who asks to who serves).
///
/// Examples:
///   blindswitch graph > graph.mmd
///   blindswitch graph --check emulated             # the profile's services and eval's
///   blindswitch graph --check real --with supervisor   # no encoder or policy of eval's
#[derive(clap::Args, Debug)]
#[command(verbatim_doc_comment)]
pub struct GraphArgs {
    /// Instead of drawing, check this rig profile (a name or a file): every topic one of its
    /// services needs has a publisher among them, every query one asks has a server. Exits
    /// with 1 and names each gap if not.
    #[arg(long, value_name = "PROFILE")]
    check: Option<String>,
    /// With --check: the services started beside the profile's own (default: those `eval`
    /// starts).
    #[arg(long, value_delimiter = ',', default_value = "encoder,policy,supervisor")]
    with: Vec<String>,
}

pub fn graph(args: GraphArgs) -> anyhow::Result<()> {
    let Some(name) = args.check else {
        print!("{}", mermaid(SPECS));
        return Ok(());
    };
    let profile = RigProfile::load(&name)?;
    let with: Vec<&str> = args.with.iter().map(String::as_str).collect();
    let set = profile_with(&profile, &with)?;
    let names: Vec<&str> = set.iter().map(|s| s.name).collect();
    let found = gaps(&set);
    let listed = names.join(", ");
    if found.is_empty() {
        println!(
            "rig profile {} with {listed}: every topic needed has a publisher, every query a server",
            profile.origin
        );
        return Ok(());
    }
    for (topic, who) in &found.unpublished {
        println!("{}: needed by {}; no service of {listed} publishes it", topic.path(), who.join(", "));
    }
    for (query, who) in &found.unserved {
        println!("{}: asked by {}; no service of {listed} serves it", query.path(), who.join(", "));
    }
    bail!(
        "rig profile {}: {} topic(s) without a publisher, {} query(ies) without a server",
        profile.origin,
        found.unpublished.len(),
        found.unserved.len()
    )
}
