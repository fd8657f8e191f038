//! [`Dispatches`]: the prepared dispatches of one training operation (each made by
//! [`GpuContext::prepare`], the crate's one dispatch path) with the uniform blocks they bind, and
//! the checks every operation makes of the regions it is handed.

use bytemuck::Pod;

use crate::error::{Error, Result};
use crate::gpu::device::dispatch::{Prepared, Workgroups, MAX_GROUPS_PER_DIM};
use crate::gpu::shader::kernels::Kernel;
use crate::gpu::train::kernels::TrainKernel;
use crate::gpu::{GpuContext, Region};

/// The dispatches of one operation, in order.
#[derive(Debug, Default)]
pub struct Dispatches {
    steps: Vec<Prepared>,
    // Buffers the operation made (uniform blocks, placeholders), held with the dispatches that bind them.
    held: Vec<wgpu::Buffer>,
}

impl Dispatches {
    /// The dispatches, in order.
    pub fn steps(&self) -> &[Prepared] {
        &self.steps
    }

    /// Records them into `pass`.
    pub fn encode(&self, pass: &mut wgpu::ComputePass<'_>) {
        for step in &self.steps {
            step.encode(pass, 0);
        }
    }

    /// Records them in one compute pass and submits it.
    pub fn submit(&self, ctx: &GpuContext, label: &str) {
        ctx.submit_pass(label, |pass| self.encode(pass));
    }

    /// Prepares `kernel` with the parameter block `params` bound as `P` and appends it.
    pub(crate) fn add<T: Pod>(
        &mut self,
        ctx: &GpuContext,
        kernel: TrainKernel,
        params: &T,
        storage: &[(&'static str, Region<'_>)],
        workgroups: Workgroups,
    ) -> Result<()> {
        let (prepared, uniform) =
            ctx.prepare_with_uniform(Kernel::Train(kernel), "P", params, storage, workgroups)?;
        self.steps.push(prepared);
        self.held.push(uniform);
        Ok(())
    }

    /// Keeps `buffer` (one the operation made) as long as the dispatches.
    pub(crate) fn hold(&mut self, buffer: wgpu::Buffer) {
        self.held.push(buffer);
    }
}

/// Refuses a region that holds fewer than `values` 4-byte values ([`Error::ShapeMismatch`] naming
/// `what`).
pub fn check_region(what: &str, region: &Region<'_>, values: usize) -> Result<()> {
    let needed = values as u64 * 4;
    if region.size >= needed {
        return Ok(());
    }
    Err(Error::ShapeMismatch {
        what: format!("GPU buffer for {what}"),
        expected: format!("at least {needed} bytes ({values} values)"),
        found: format!("{} bytes", region.size),
    })
}

/// The row length a 256-wide kernel over `n` elements linearises with (the crate's one fold).
pub fn row_len(n: usize) -> u32 {
    Workgroups::invocations(n).row_len(0)
}

/// A count as the `u32` a parameter block holds, refused past `u32::MAX`.
pub fn count_u32(what: &str, n: usize) -> Result<u32> {
    u32::try_from(n).map_err(|_| Error::Limit {
        what: format!("GPU training kernel {what}"),
        limit: format!("{} values", u32::MAX),
        found: format!("{n} values"),
    })
}

/// A grid of exactly `groups` workgroups (tiles × channels, chunks), refused where a dimension
/// exceeds what every device accepts.
pub fn fixed_grid(what: &str, groups: [usize; 3]) -> Result<Workgroups> {
    match groups.iter().find(|&&g| g > MAX_GROUPS_PER_DIM as usize) {
        None => Ok(Workgroups::Fixed(groups.map(|g| g.max(1) as u32))),
        Some(g) => Err(Error::Limit {
            what: format!("GPU training kernel {what}"),
            limit: format!("{MAX_GROUPS_PER_DIM} workgroups per grid dimension"),
            found: format!("{g} workgroups"),
        }),
    }
}
