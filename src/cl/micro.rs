//! The OpenCL micro gather: the hierarchy and materials uploaded once per device, lobe tasks
//! processed in device-sized batches, split across devices in proportion to their measured speed.

use super::program::{build, micro_program};
use super::{ClDevice, ClError, ClResult, DeviceInfo, api};
use crate::material::Material;
use crate::material::gpu::{GpuMaterial, gpu_materials};
use crate::math::Rgb;
use crate::micro::MicroParams;
use crate::micro::hierarchy::{Hierarchy, Node};
use crate::micro::task::LobeTask;
use opencl3::command_queue::{CL_QUEUE_PROFILING_ENABLE, CommandQueue};
use opencl3::kernel::{ExecuteKernel, Kernel};
use opencl3::memory::{Buffer, CL_MEM_READ_ONLY, CL_MEM_WRITE_ONLY};
use opencl3::program::Program;
use opencl3::types::{CL_BLOCKING, cl_float, cl_uint};
use std::ptr;
use std::time::Instant;

/// How gather work maps onto the device.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Mapping {
    /// One work-item per lobe task, its buffers in private memory.
    WorkItem,
    /// Work-groups of lobe tasks whose buffers live in local memory.
    LocalMemory,
}

impl std::str::FromStr for Mapping {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "workitem" | "private" => Ok(Mapping::WorkItem),
            "local" => Ok(Mapping::LocalMemory),
            _ => Err(format!("unknown mapping '{s}' (workitem, local)")),
        }
    }
}

struct DeviceState {
    dev: ClDevice,
    queue: CommandQueue,
    _program: Program,
    kernel: Kernel,
    nodes: Buffer<Node>,
    mats: Buffer<GpuMaterial>,
    /// Measured lobe tasks per second (for splitting batches); 0 until a first part has run.
    speed: f64,
    local_items: usize,
    npix: usize,
}

// OpenCL objects are thread-safe handles per the spec; each device state is used by one thread.
unsafe impl Send for DeviceState {}

#[derive(Clone, Debug, Default, serde::Serialize)]
pub struct ClStats {
    /// Sum over devices of kernel time from profiling events.
    pub kernel_seconds: f64,
    /// Wall time of the gather calls (uploads, kernels, downloads).
    pub wall_seconds: f64,
    pub visits: u64,
    pub tasks: u64,
    /// Share of the tasks of the last batch per device (names, fraction).
    pub shares: Vec<(String, f64)>,
}

pub struct MicroGatherCl {
    devices: Vec<DeviceState>,
    leaves: u32,
    threshold: f32,
    pub mapping: Mapping,
    pub batch: usize,
    pub stats: ClStats,
}

impl MicroGatherCl {
    /// Builds the program for `materials` and uploads `h` on every device in `infos`.
    pub fn new(
        infos: Vec<DeviceInfo>,
        materials: &[Material],
        h: &Hierarchy,
        params: &MicroParams,
        mapping: Mapping,
        inject: Option<&str>,
    ) -> ClResult<Self> {
        let res = params.resolution.clamp(4, 32);
        let src = micro_program(materials, res, inject)?;
        let gpu_mats: Vec<GpuMaterial> = gpu_materials(materials);
        let node_bytes = (h.nodes.len().max(1) * std::mem::size_of::<Node>()) as u64;
        let mut devices = vec![];
        for info in infos {
            if node_bytes > info.max_alloc || node_bytes > info.global_mem * 9 / 10 {
                return Err(ClError::Memory(format!(
                    "the point hierarchy needs {:.1} MiB but {} allows {:.1} MiB per allocation ({:.1} MiB global)",
                    node_bytes as f64 / 1048576.0,
                    info.name,
                    info.max_alloc as f64 / 1048576.0,
                    info.global_mem as f64 / 1048576.0
                )));
            }
            let dev = ClDevice::open(info)?;
            let program = build(&dev, &src)?;
            let name = match mapping {
                Mapping::WorkItem => "micro_gather",
                Mapping::LocalMemory => "micro_gather_local",
            };
            let kernel = api("clCreateKernel", Kernel::create(&program, name))?;
            #[allow(deprecated)]
            let queue = api(
                "clCreateCommandQueue",
                CommandQueue::create_default(&dev.context, CL_QUEUE_PROFILING_ENABLE),
            )?;
            let mut nodes = api("clCreateBuffer(nodes)", unsafe {
                Buffer::<Node>::create(
                    &dev.context,
                    CL_MEM_READ_ONLY,
                    h.nodes.len().max(1),
                    ptr::null_mut(),
                )
            })?;
            let mut mats = api("clCreateBuffer(materials)", unsafe {
                Buffer::<GpuMaterial>::create(
                    &dev.context,
                    CL_MEM_READ_ONLY,
                    gpu_mats.len().max(1),
                    ptr::null_mut(),
                )
            })?;
            if !h.nodes.is_empty() {
                api("upload nodes", unsafe {
                    queue.enqueue_write_buffer(&mut nodes, CL_BLOCKING, 0, &h.nodes, &[])
                })?;
            }
            if !gpu_mats.is_empty() {
                api("upload materials", unsafe {
                    queue.enqueue_write_buffer(&mut mats, CL_BLOCKING, 0, &gpu_mats, &[])
                })?;
            }
            let npix = (res * res) as u64;
            let local_items =
                ((dev.info.local_mem.saturating_sub(1024)) / (npix * 8)).clamp(1, 32) as usize;
            devices.push(DeviceState {
                dev,
                queue,
                _program: program,
                kernel,
                nodes,
                mats,
                speed: 0.0,
                local_items,
                npix: npix as usize,
            });
        }
        if devices.is_empty() {
            return Err(ClError::NoDevice("none selected".into()));
        }
        // Several devices re-balance after every batch: smaller batches adapt sooner.
        let batch = if devices.len() > 1 { 1 << 17 } else { 1 << 20 };
        Ok(MicroGatherCl {
            devices,
            leaves: h.leaves,
            threshold: params.threshold,
            mapping,
            batch,
            stats: ClStats::default(),
        })
    }

    pub fn device_names(&self) -> Vec<String> {
        self.devices
            .iter()
            .map(|d| d.dev.info.name.clone())
            .collect()
    }

    /// Per-task buffer sums, in task order.
    pub fn gather_tasks(&mut self, tasks: &[LobeTask]) -> ClResult<Vec<Rgb>> {
        let t0 = Instant::now();
        let mut out = Vec::with_capacity(tasks.len());
        let mut rest = tasks;
        if self.devices.len() > 1 && self.devices.iter().any(|d| d.speed == 0.0) {
            // Calibration: before any speed is known, each device takes a small probe sized by
            // its compute units (a GPU's units are worth far more lanes than a CPU core), so that
            // a CPU device does not get half of a first batch that a GPU finishes a hundred times
            // sooner.
            let want: Vec<usize> = self
                .devices
                .iter()
                .map(|d| {
                    let per_cu = if d.dev.info.is_gpu { 32 } else { 8 };
                    per_cu * d.dev.info.compute_units.max(1) as usize
                })
                .collect();
            // A short list is shared in the same proportions, so every device gets measured.
            let scale = (rest.len() as f64 / want.iter().sum::<usize>() as f64).min(1.0);
            let mut bounds = vec![0usize];
            for w in want {
                let n = ((w as f64 * scale) as usize).max(1);
                bounds.push((bounds[bounds.len() - 1] + n).min(rest.len()));
            }
            let probe = bounds[bounds.len() - 1];
            out.extend(self.run_split(&rest[..probe], &bounds)?);
            rest = &rest[probe..];
        }
        for batch in rest.chunks(self.batch.max(1)) {
            // Split by measured speed: device k takes a share ∝ speed_k (a device still
            // unmeasured counts as the slowest measured one).
            let slowest = self
                .devices
                .iter()
                .map(|d| d.speed)
                .filter(|&s| s > 0.0)
                .fold(f64::INFINITY, f64::min);
            let speed = |s: f64| {
                if s > 0.0 {
                    s
                } else if slowest.is_finite() {
                    slowest
                } else {
                    1.0
                }
            };
            let total: f64 = self.devices.iter().map(|d| speed(d.speed)).sum();
            let mut bounds = vec![0usize];
            let mut acc = 0.0;
            for d in &self.devices {
                acc += speed(d.speed) / total;
                bounds.push(((acc * batch.len() as f64).round() as usize).min(batch.len()));
            }
            *bounds.last_mut().unwrap() = batch.len();
            out.extend(self.run_split(batch, &bounds)?);
        }
        self.stats.tasks += tasks.len() as u64;
        self.stats.wall_seconds += t0.elapsed().as_secs_f64();
        Ok(out)
    }

    /// Runs `batch[bounds[k]..bounds[k+1]]` on device k, all devices at once, and updates their
    /// measured speeds and the statistics.
    fn run_split(&mut self, batch: &[LobeTask], bounds: &[usize]) -> ClResult<Vec<Rgb>> {
        let (leaves, threshold, mapping) = (self.leaves, self.threshold, self.mapping);
        let results: Vec<ClResult<(Vec<Rgb>, f64, u64)>> = std::thread::scope(|s| {
            let handles: Vec<_> = self
                .devices
                .iter_mut()
                .enumerate()
                .map(|(k, d)| {
                    let part = &batch[bounds[k]..bounds[k + 1]];
                    s.spawn(move || run_part(d, part, leaves, threshold, mapping))
                })
                .collect();
            handles
                .into_iter()
                .map(|h| h.join().expect("OpenCL worker thread panicked"))
                .collect()
        });
        let mut out = Vec::with_capacity(batch.len());
        self.stats.shares.clear();
        for (k, r) in results.into_iter().enumerate() {
            let (v, secs, visits) = r?;
            let n = bounds[k + 1] - bounds[k];
            if n > 0 && secs > 0.0 {
                self.devices[k].speed = n as f64 / secs;
            }
            self.stats.kernel_seconds += secs;
            self.stats.visits += visits;
            self.stats.shares.push((
                self.devices[k].dev.info.name.clone(),
                n as f64 / batch.len().max(1) as f64,
            ));
            out.extend(v);
        }
        Ok(out)
    }
}

fn run_part(
    d: &mut DeviceState,
    part: &[LobeTask],
    leaves: u32,
    threshold: f32,
    mapping: Mapping,
) -> ClResult<(Vec<Rgb>, f64, u64)> {
    if part.is_empty() {
        return Ok((vec![], 0.0, 0));
    }
    let n = part.len();
    let ctx = &d.dev.context;
    let mut tasks = api("clCreateBuffer(tasks)", unsafe {
        Buffer::<LobeTask>::create(ctx, CL_MEM_READ_ONLY, n, ptr::null_mut())
    })?;
    let out = api("clCreateBuffer(out)", unsafe {
        Buffer::<cl_float>::create(ctx, CL_MEM_WRITE_ONLY, 3 * n, ptr::null_mut())
    })?;
    let visits = api("clCreateBuffer(visits)", unsafe {
        Buffer::<cl_uint>::create(ctx, CL_MEM_WRITE_ONLY, n, ptr::null_mut())
    })?;
    api("upload tasks", unsafe {
        d.queue
            .enqueue_write_buffer(&mut tasks, CL_BLOCKING, 0, part, &[])
    })?;
    let ntasks = n as cl_uint;
    let mut exec = ExecuteKernel::new(&d.kernel);
    unsafe {
        exec.set_arg(&d.nodes)
            .set_arg(&leaves)
            .set_arg(&tasks)
            .set_arg(&d.mats)
            .set_arg(&ntasks)
            .set_arg(&threshold)
            .set_arg(&out)
            .set_arg(&visits);
    }
    let local = match mapping {
        Mapping::WorkItem => 64usize,
        Mapping::LocalMemory => d.local_items,
    };
    let global = n.div_ceil(local) * local;
    exec.set_global_work_size(global).set_local_work_size(local);
    if mapping == Mapping::LocalMemory {
        // One depth (float) and one node index (uint) per pixel per work-item.
        unsafe {
            exec.set_arg_local_buffer(local * d.npix * 4)
                .set_arg_local_buffer(local * d.npix * 4);
        }
    }
    let ev = api("clEnqueueNDRangeKernel", unsafe {
        exec.enqueue_nd_range(&d.queue)
    })?;
    api("clWaitForEvents", ev.wait())?;
    let secs = match (ev.profiling_command_start(), ev.profiling_command_end()) {
        (Ok(a), Ok(b)) if b > a => (b - a) as f64 * 1e-9,
        _ => 0.0,
    };
    let mut host = vec![0.0f32; 3 * n];
    let mut hv = vec![0u32; n];
    api("download results", unsafe {
        d.queue
            .enqueue_read_buffer(&out, CL_BLOCKING, 0, &mut host, &[])
    })?;
    api("download visits", unsafe {
        d.queue
            .enqueue_read_buffer(&visits, CL_BLOCKING, 0, &mut hv, &[])
    })?;
    let v = host
        .chunks_exact(3)
        .map(|c| Rgb::new(c[0], c[1], c[2]))
        .collect();
    Ok((v, secs, hv.iter().map(|&x| x as u64).sum()))
}
