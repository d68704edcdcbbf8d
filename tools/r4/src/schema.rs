//! `r4 schema --json`: the bus as a foreign language must mirror it (`r4_bus::schema`).

use anyhow::bail;
use clap::Args;
use r4_bus::schema::schema;
use r4_bus::services::{self, Namespace};

#[derive(Args)]
pub struct SchemaArgs {
    /// Print JSON (the only format so far; the flag keeps room for a readable one).
    #[arg(long)]
    json: bool,
    /// The namespace whose service names to print.
    #[arg(long, default_value = services::DEFAULT_NAMESPACE)]
    namespace: String,
}

impl SchemaArgs {
    /// `--json` was given.
    pub fn json(&self) -> bool {
        self.json
    }
}

pub fn main(a: SchemaArgs) -> anyhow::Result<()> {
    if !a.json {
        bail!("say `r4 schema --json` (the schema is printed as JSON only)");
    }
    let ns = Namespace::new(&a.namespace)?;
    let text = serde_json::to_string_pretty(&schema(&ns))?;
    println!("{text}");
    Ok(())
}
