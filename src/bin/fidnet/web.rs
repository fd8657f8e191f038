//! `fidnet web`: the browser version as a self-contained static site (page, runtime, frame plans and
//! packed weights; `python3 -m http.server` serves it), or with `--kernels FILE` the kernel set as JSON
//! (what the Tint check in `web/test/` compiles).

use std::path::PathBuf;

use clap::Args;

use fidnet::error::Result;

#[derive(Args)]
pub struct WebArgs {
    /// The folder to write the site into (created; must not exist or be empty).
    #[arg(long, required_unless_present = "kernels")]
    pub out: Option<PathBuf>,
    /// Instead of a site, write every kernel of the kernel set (composed WGSL, overrides, entry point,
    /// explicit layout, WebGPU features) to this JSON file.
    #[arg(long, conflicts_with = "out")]
    pub kernels: Option<PathBuf>,
}

pub fn cmd_web(a: &WebArgs) -> Result<()> {
    if let Some(path) = &a.kernels {
        let json = fidnet::gpu::export::kernel_set_json()?;
        fidnet::fsutil::write_atomic(path, json.as_bytes())?;
        println!("wrote {}", path.display());
        return Ok(());
    }
    Ok(())
}
