//! The OpenCL micro gather: the hierarchy and materials uploaded once per device, lobe tasks
//! processed in device-sized batches; several devices pull chunks sized by their measured speed
//! from one shared queue, and a device that fails leaves its work to the others.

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
use opencl3::types::{CL_BLOCKING, cl_float, cl_uint, cl_ulong};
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
    /// The hierarchy's cover masks ([`crate::micro::cover`]).
    masks: Buffer<cl_ulong>,
    use_masks: bool,
    mats: Buffer<GpuMaterial>,
    /// Its chunk size in a multi-device gather (chunk 0 until the first).
    pacing: ChunkPacing,
    /// Why it failed mid-render: the other devices take its work from then on.
    failed: Option<String>,
    /// `Some(n)`: its launch after `n` more fails as an out-of-resources device would (tests).
    fail_in: Option<u32>,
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
    /// Share of the tasks of the last gather call per device (names, fraction).
    pub shares: Vec<(String, f64)>,
    /// Passes over the work in the last call: 1, and one more after each device failure.
    pub rounds: u32,
}

pub struct MicroGatherCl {
    devices: Vec<DeviceState>,
    leaves: u32,
    threshold: f32,
    pub mapping: Mapping,
    pub batch: usize,
    pub stats: ClStats,
    /// `Some(calls)`: every later [`gather_tasks`](Self::gather_tasks) fails as a device that
    /// runs out of resources would, and counts itself in `calls`. How tests reach the fallback
    /// of a GPU that fails mid-render.
    #[doc(hidden)]
    pub simulate_failure: Option<u32>,
}

/// The devices of a [`MicroGatherCl`] with their programs built and materials uploaded,
/// waiting for the hierarchy ([`MicroGatherCl::compile`]).
pub struct CompiledMicroCl {
    devices: Vec<CompiledDevice>,
    resolution: u32,
    threshold: f32,
    mapping: Mapping,
}

struct CompiledDevice {
    dev: ClDevice,
    queue: CommandQueue,
    program: Program,
    kernel: Kernel,
    mats: Buffer<GpuMaterial>,
}

// As for `DeviceState`: thread-safe handles, each used by one thread at a time.
unsafe impl Send for CompiledDevice {}

impl CompiledMicroCl {
    /// Uploads the hierarchy `h` on every device: the gather is ready.
    pub fn upload(self, h: &Hierarchy) -> ClResult<MicroGatherCl> {
        let CompiledMicroCl {
            devices: compiled,
            resolution: res,
            threshold,
            mapping,
        } = self;
        let node_bytes = (h.nodes.len().max(1) * std::mem::size_of::<Node>()) as u64;
        let mask_bytes = (h.cover_masks.len().max(1) * 8) as u64;
        let mut devices = vec![];
        for c in compiled {
            let info = &c.dev.info;
            if node_bytes.max(mask_bytes) > info.max_alloc
                || node_bytes + mask_bytes > info.global_mem * 9 / 10
            {
                return Err(ClError::Memory(format!(
                    "the point hierarchy needs {:.1} MiB (nodes and cover masks) but {} allows {:.1} MiB per allocation ({:.1} MiB global)",
                    (node_bytes + mask_bytes) as f64 / 1048576.0,
                    info.name,
                    info.max_alloc as f64 / 1048576.0,
                    info.global_mem as f64 / 1048576.0
                )));
            }
            let mut nodes = api("clCreateBuffer(nodes)", unsafe {
                Buffer::<Node>::create(
                    &c.dev.context,
                    CL_MEM_READ_ONLY,
                    h.nodes.len().max(1),
                    ptr::null_mut(),
                )
            })?;
            let mut masks = api("clCreateBuffer(cover masks)", unsafe {
                Buffer::<cl_ulong>::create(
                    &c.dev.context,
                    CL_MEM_READ_ONLY,
                    h.cover_masks.len().max(1),
                    ptr::null_mut(),
                )
            })?;
            if !h.cover_masks.is_empty() {
                api("upload cover masks", unsafe {
                    c.queue
                        .enqueue_write_buffer(&mut masks, CL_BLOCKING, 0, &h.cover_masks, &[])
                })?;
            }
            if !h.nodes.is_empty() {
                api("upload nodes", unsafe {
                    c.queue
                        .enqueue_write_buffer(&mut nodes, CL_BLOCKING, 0, &h.nodes, &[])
                })?;
            }
            let npix = (res * res) as u64;
            let local_items =
                ((c.dev.info.local_mem.saturating_sub(1024)) / (npix * 8)).clamp(1, 32) as usize;
            devices.push(DeviceState {
                dev: c.dev,
                queue: c.queue,
                _program: c.program,
                kernel: c.kernel,
                nodes,
                masks,
                use_masks: !h.cover_masks.is_empty(),
                mats: c.mats,
                pacing: ChunkPacing::default(),
                failed: None,
                fail_in: None,
                local_items,
                npix: npix as usize,
            });
        }
        // A first launch with no work on every device, all at once: drivers that finish compiling
        // a kernel at its first launch (PoCL specialises it for the work-group size then) pay
        // for that here, not inside the first chunk of a gather that other devices wait on.
        let warmed: Vec<ClResult<()>> = std::thread::scope(|s| {
            let handles: Vec<_> = devices
                .iter_mut()
                .map(|d| s.spawn(move || warm_up(d, h.leaves, threshold, mapping)))
                .collect();
            handles
                .into_iter()
                .map(|h| h.join().expect("OpenCL warm-up thread panicked"))
                .collect()
        });
        warmed.into_iter().collect::<ClResult<Vec<()>>>()?;
        // The largest launch (one device), or the largest chunk a device pulls (several).
        let batch = 1 << 20;
        Ok(MicroGatherCl {
            devices,
            leaves: h.leaves,
            threshold,
            mapping,
            batch,
            stats: ClStats::default(),
            simulate_failure: None,
        })
    }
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
        Self::compile(infos, materials, params, mapping, inject)?.upload(h)
    }

    /// Opens the devices in `infos`, builds the program for `materials` and uploads them: all
    /// that needs no hierarchy, so that a kernel that does not build fails before the minutes a
    /// hierarchy build may take, not after ([`CompiledMicroCl::upload`] finishes).
    pub fn compile(
        infos: Vec<DeviceInfo>,
        materials: &[Material],
        params: &MicroParams,
        mapping: Mapping,
        inject: Option<&str>,
    ) -> ClResult<CompiledMicroCl> {
        let res = params.resolution.clamp(4, 32);
        let src = micro_program(materials, res, inject)?;
        let gpu_mats: Vec<GpuMaterial> = gpu_materials(materials);
        let mut devices = vec![];
        for info in infos {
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
            let mut mats = api("clCreateBuffer(materials)", unsafe {
                Buffer::<GpuMaterial>::create(
                    &dev.context,
                    CL_MEM_READ_ONLY,
                    gpu_mats.len().max(1),
                    ptr::null_mut(),
                )
            })?;
            if !gpu_mats.is_empty() {
                api("upload materials", unsafe {
                    queue.enqueue_write_buffer(&mut mats, CL_BLOCKING, 0, &gpu_mats, &[])
                })?;
            }
            devices.push(CompiledDevice {
                dev,
                queue,
                program,
                kernel,
                mats,
            });
        }
        if devices.is_empty() {
            return Err(ClError::NoDevice("none selected".into()));
        }
        Ok(CompiledMicroCl {
            devices,
            resolution: res,
            threshold: params.threshold,
            mapping,
        })
    }

    /// Writes the nodes of `h` over those uploaded, on every device: a relit hierarchy
    /// ([`Hierarchy::relight`]) keeps its tree and cover masks, so only the nodes' radiance moved.
    pub fn replace_nodes(&mut self, h: &Hierarchy) -> ClResult<()> {
        // The buffers hold 2·leaves − 1 nodes.
        if h.leaves != self.leaves {
            return Err(ClError::Memory(format!(
                "a relit hierarchy must keep its tree: {} leaves uploaded, {} given",
                self.leaves, h.leaves
            )));
        }
        if h.nodes.is_empty() {
            return Ok(());
        }
        // A device that failed gathers nothing more (and may not take an upload either).
        for d in self.devices.iter_mut().filter(|d| d.failed.is_none()) {
            api("upload nodes", unsafe {
                d.queue
                    .enqueue_write_buffer(&mut d.nodes, CL_BLOCKING, 0, &h.nodes, &[])
            })?;
        }
        Ok(())
    }

    /// Whether every device is a GPU: the gather then leaves the host's cores free.
    pub fn all_gpus(&self) -> bool {
        self.devices.iter().all(|d| d.dev.info.is_gpu)
    }

    pub fn device_names(&self) -> Vec<String> {
        self.devices
            .iter()
            .map(|d| d.dev.info.name.clone())
            .collect()
    }

    /// Per-task buffer sums, in task order. A device that fails hands its part, and its share
    /// of every later call, to the others; the call fails only when none is left (the caller's
    /// CPU gather then takes over).
    pub fn gather_tasks(&mut self, tasks: &[LobeTask]) -> ClResult<Vec<Rgb>> {
        if let Some(calls) = &mut self.simulate_failure {
            *calls += 1;
            return Err(ClError::Api {
                what: "clEnqueueNDRangeKernel (simulated)".into(),
                code: -5,
            });
        }
        let t0 = Instant::now();
        let mut out = vec![Rgb::ZERO; tasks.len()];
        let mut counts = vec![0usize; self.devices.len()];
        // This round's tasks and where each sits in `tasks`: all of them, then what failed.
        let mut work: std::borrow::Cow<[LobeTask]> = tasks.into();
        let mut origin: Vec<usize> = (0..tasks.len()).collect();
        let mut last_error = None;
        self.stats.rounds = 0;
        while !work.is_empty() {
            // Each round ends with the work done or one more device failed.
            self.stats.rounds += 1;
            if self.stats.rounds as usize > self.devices.len() + 1 {
                // Cannot happen unless a failed device was given work again: the CPU takes over
                // rather than the loop running on.
                return Err(ClError::Memory(
                    "internal: the device hand-over did not converge".into(),
                ));
            }
            let live: Vec<usize> = (0..self.devices.len())
                .filter(|&k| self.devices[k].failed.is_none())
                .collect();
            if live.is_empty() {
                return Err(last_error.unwrap_or_else(|| {
                    let why: Vec<String> = self
                        .failed_devices()
                        .into_iter()
                        .map(|(d, e)| format!("{d}: {e}"))
                        .collect();
                    ClError::Memory(format!(
                        "every OpenCL device of this gather has failed ({})",
                        why.join("; ")
                    ))
                }));
            }
            let round = self.run_round(&live, &work);
            let survivors = live.len() - round.iter().filter(|p| p.failed.is_some()).count();
            let mut failed_ranges = vec![];
            for part in round {
                counts[part.device] += part.done.iter().map(|(_, v)| v.len()).sum::<usize>();
                self.stats.kernel_seconds += part.kernel_seconds;
                self.stats.visits += part.visits;
                for (start, v) in part.done {
                    for (i, c) in v.into_iter().enumerate() {
                        out[origin[start + i]] = c;
                    }
                }
                if let Some((range, e)) = part.failed {
                    let d = &mut self.devices[part.device];
                    // Without survivors the caller reports it (the CPU takes over).
                    if survivors > 0 {
                        eprintln!(
                            "warning: OpenCL device #{} ({}) failed ({e}); the other {survivors} device(s) take its work",
                            part.device, d.dev.info.name
                        );
                    }
                    d.failed = Some(e.to_string());
                    failed_ranges.push(range);
                    last_error = Some(e);
                }
            }
            let (next, next_origin) = next_round(&work, &origin, failed_ranges);
            work = next.into();
            origin = next_origin;
        }
        self.stats.shares = self
            .devices
            .iter()
            .zip(&counts)
            .map(|(d, &n)| {
                (
                    d.dev.info.name.clone(),
                    n as f64 / tasks.len().max(1) as f64,
                )
            })
            .collect();
        self.stats.tasks += tasks.len() as u64;
        self.stats.wall_seconds += t0.elapsed().as_secs_f64();
        Ok(out)
    }

    /// The devices that failed mid-render (`#index (name)`), with why.
    pub fn failed_devices(&self) -> Vec<(String, String)> {
        self.devices
            .iter()
            .enumerate()
            .filter_map(|(k, d)| Some((format!("#{k} ({})", d.dev.info.name), d.failed.clone()?)))
            .collect()
    }

    /// The names of the devices that have not failed.
    pub fn working_device_names(&self) -> Vec<String> {
        self.devices
            .iter()
            .filter(|d| d.failed.is_none())
            .map(|d| d.dev.info.name.clone())
            .collect()
    }

    /// Makes device `k`'s launch after `launches` more fail (tests of the hand-over).
    #[doc(hidden)]
    pub fn simulate_device_failure(&mut self, k: usize, launches: u32) {
        self.devices[k].fail_in = Some(launches);
    }

    /// One pass of the `live` devices over `work`: one device in batches, several pulling
    /// chunks from one shared cursor until it is used up. Each device starts with a chunk sized
    /// by its compute units (256 tasks per GPU unit, 8 per CPU core), a GPU doubles it while that
    /// still raises its speed (it needs tens of thousands of tasks to be busy), and then chunks
    /// are sized to about [`CHUNK_SECONDS`] of the device's speed. A device that runs slower than
    /// it measured, or shares the host's cores with another, just takes fewer chunks. The split
    /// fixed in advance from a probe that this replaces left the GPU idle while PoCL finished its
    /// share: an H100 with 16-core PoCL took 38.7 s for a living-room batch the H100 alone did in
    /// 6.5 s. A device that fails stops pulling; its failed chunk (one device: the rest of the
    /// work) comes back in its part.
    fn run_round(&mut self, live: &[usize], work: &[LobeTask]) -> Vec<RoundPart> {
        use std::sync::atomic::{AtomicUsize, Ordering};
        let (leaves, threshold, mapping) = (self.leaves, self.threshold, self.mapping);
        let max_chunk = self.batch.max(1);
        if let [k] = *live {
            // The last device left: a failure ends the call (the caller's CPU gather takes the
            // whole batch), so the rest of the work is handed back only for the bookkeeping.
            let d = &mut self.devices[k];
            let mut part = RoundPart::new(k);
            for start in (0..work.len()).step_by(max_chunk) {
                let batch = &work[start..(start + max_chunk).min(work.len())];
                match run_part(d, batch, leaves, threshold, mapping) {
                    Ok((v, secs, visits)) => {
                        part.kernel_seconds += secs;
                        part.visits += visits;
                        part.done.push((start, v));
                    }
                    Err(e) => {
                        part.failed = Some((start..work.len(), e));
                        break;
                    }
                }
            }
            return vec![part];
        }
        let cursor = AtomicUsize::new(0);
        // MICRORENDER_CL_TRACE=1 logs every chunk (device, range, wall and kernel time).
        let trace = std::env::var_os("MICRORENDER_CL_TRACE").is_some_and(|v| v != "0");
        std::thread::scope(|s| {
            let handles: Vec<_> = self
                .devices
                .iter_mut()
                .enumerate()
                .filter(|(k, _)| live.contains(k))
                .map(|(k, d)| {
                    let cursor = &cursor;
                    s.spawn(move || -> RoundPart {
                        let per_cu = if d.dev.info.is_gpu { 256 } else { 8 };
                        if d.pacing.chunk == 0 {
                            d.pacing.chunk = per_cu * d.dev.info.compute_units.max(1) as usize;
                        }
                        let mut part = RoundPart::new(k);
                        loop {
                            let want = d.pacing.chunk.clamp(1, max_chunk);
                            let start = cursor.fetch_add(want, Ordering::Relaxed);
                            if start >= work.len() {
                                break;
                            }
                            let range = start..(start + want).min(work.len());
                            let t = Instant::now();
                            let (v, kernel, vis) =
                                match run_part(d, &work[range.clone()], leaves, threshold, mapping)
                                {
                                    Ok(r) => r,
                                    Err(e) => {
                                        part.failed = Some((range, e));
                                        break;
                                    }
                                };
                            let wall = t.elapsed().as_secs_f64();
                            let speed = range.len() as f64 / wall.max(1e-9);
                            d.pacing =
                                next_chunk(d.dev.info.is_gpu, d.pacing, want, range.len(), speed);
                            if trace {
                                eprintln!(
                                    "cl chunk: {} tasks {}..{} in {wall:.3}s (kernel {kernel:.3}s)",
                                    d.dev.info.name, range.start, range.end
                                );
                            }
                            part.kernel_seconds += kernel;
                            part.visits += vis;
                            part.done.push((start, v));
                        }
                        part
                    })
                })
                .collect();
            handles
                .into_iter()
                .map(|h| h.join().expect("OpenCL worker thread panicked"))
                .collect()
        })
    }
}

/// The next round's work: the items of `failed` ranges of this round's `work`, with their
/// places in the call's task list (`origin` maps this round's indices there).
fn next_round<T: Copy>(
    work: &[T],
    origin: &[usize],
    failed: Vec<std::ops::Range<usize>>,
) -> (Vec<T>, Vec<usize>) {
    failed
        .into_iter()
        .flatten()
        .map(|i| (work[i], origin[i]))
        .unzip()
}

/// What one device did in a round of [`MicroGatherCl::gather_tasks`]: its chunks' sums (by
/// start in the round's work), its kernel time and visits, and the chunk it failed on.
struct RoundPart {
    device: usize,
    done: Vec<(usize, Vec<Rgb>)>,
    kernel_seconds: f64,
    visits: u64,
    failed: Option<(std::ops::Range<usize>, ClError)>,
}

impl RoundPart {
    fn new(device: usize) -> Self {
        RoundPart {
            device,
            done: vec![],
            kernel_seconds: 0.0,
            visits: 0,
            failed: None,
        }
    }
}

/// A device's chunk size in a multi-device gather, and its speed at the size before the last
/// doubling.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct ChunkPacing {
    pub chunk: usize,
    pub smaller_chunk_speed: f64,
}

/// The next chunk after one of `len` tasks (of `want` asked) ran at `speed` tasks/s. A CPU device
/// runs its tasks core by core: sized by speed alone. A GPU's time is the slowest task's latency
/// until the chunk fills it, so a small chunk measures slow however often it runs: it doubles
/// while that raises the speed clearly over the last size's, then follows the speed, never
/// shrinking. A short last chunk (`len < want`) tells nothing about the size.
pub fn next_chunk(
    is_gpu: bool,
    p: ChunkPacing,
    want: usize,
    len: usize,
    speed: f64,
) -> ChunkPacing {
    let by_speed = (speed * CHUNK_SECONDS) as usize;
    let full = len == want;
    if !is_gpu {
        ChunkPacing {
            chunk: by_speed.max(1),
            ..p
        }
    } else if full && speed > 1.2 * p.smaller_chunk_speed {
        ChunkPacing {
            chunk: want.saturating_mul(2),
            smaller_chunk_speed: speed,
        }
    } else if full {
        ChunkPacing {
            chunk: p.chunk.max(by_speed),
            ..p
        }
    } else {
        p
    }
}

/// Target duration of one chunk of a multi-device gather: long enough to hide launch and
/// transfer latency, short enough that the devices finish within about that of each other.
pub const CHUNK_SECONDS: f64 = 0.25;

/// Launches the kernel once with no tasks (one work-group that returns at once).
fn warm_up(d: &DeviceState, leaves: u32, threshold: f32, mapping: Mapping) -> ClResult<()> {
    launch(d, &[], leaves, threshold, mapping).map(|_| ())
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
    match d.fail_in {
        Some(0) => {
            return Err(ClError::Api {
                what: "clEnqueueNDRangeKernel (simulated)".into(),
                code: -5,
            });
        }
        Some(n) => d.fail_in = Some(n - 1),
        None => {}
    }
    launch(d, part, leaves, threshold, mapping)
}

/// Uploads `part`, runs the kernel over it and downloads sums, kernel seconds and visits. An
/// empty part still launches one work-group, which returns at once.
fn launch(
    d: &DeviceState,
    part: &[LobeTask],
    leaves: u32,
    threshold: f32,
    mapping: Mapping,
) -> ClResult<(Vec<Rgb>, f64, u64)> {
    let n = part.len();
    let ctx = &d.dev.context;
    let mut tasks = api("clCreateBuffer(tasks)", unsafe {
        Buffer::<LobeTask>::create(ctx, CL_MEM_READ_ONLY, n.max(1), ptr::null_mut())
    })?;
    let out = api("clCreateBuffer(out)", unsafe {
        Buffer::<cl_float>::create(ctx, CL_MEM_WRITE_ONLY, 3 * n.max(1), ptr::null_mut())
    })?;
    let visits = api("clCreateBuffer(visits)", unsafe {
        Buffer::<cl_uint>::create(ctx, CL_MEM_WRITE_ONLY, n.max(1), ptr::null_mut())
    })?;
    if n > 0 {
        api("upload tasks", unsafe {
            d.queue
                .enqueue_write_buffer(&mut tasks, CL_BLOCKING, 0, part, &[])
        })?;
    }
    let ntasks = n as cl_uint;
    let mut exec = ExecuteKernel::new(&d.kernel);
    unsafe {
        let use_masks = cl_uint::from(d.use_masks);
        exec.set_arg(&d.nodes)
            .set_arg(&d.masks)
            .set_arg(&use_masks)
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
    let global = n.div_ceil(local).max(1) * local;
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
    if n == 0 {
        return Ok((vec![], secs, 0));
    }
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

#[cfg(test)]
mod tests {
    use super::*;

    /// Three rounds of hand-over: each item keeps its place in the call's task list.
    #[test]
    fn failed_work_keeps_its_places_over_rounds() {
        let items: Vec<u32> = (100..120).collect();
        let origin: Vec<usize> = (0..items.len()).collect();
        let (work, origin) = next_round(&items, &origin, vec![3..7, 12..15]);
        assert_eq!(work, [103, 104, 105, 106, 112, 113, 114]);
        assert_eq!(origin, [3, 4, 5, 6, 12, 13, 14]);
        let (work, origin) = next_round(&work, &origin, vec![1..2, 4..6]);
        assert_eq!(work, [104, 112, 113]);
        assert_eq!(origin, [4, 12, 13]);
        for (w, o) in work.iter().zip(&origin) {
            assert_eq!(items[*o], *w);
        }
    }

    /// A GPU model: 0.6 s of latency until 65 k tasks fill it, 60 k tasks/s beyond.
    fn gpu_seconds(n: usize) -> f64 {
        0.6f64.max(n as f64 / 60_000.0)
    }

    #[test]
    fn gpu_chunks_grow_past_latency_and_cpu_chunks_follow_speed() {
        let mut p = ChunkPacing {
            chunk: 4224,
            smaller_chunk_speed: 0.0,
        };
        for _ in 0..12 {
            let n = p.chunk;
            p = next_chunk(true, p, n, n, n as f64 / gpu_seconds(n));
        }
        // Saturated: a chunk keeps the GPU busy for its full speed (≥ 36 k tasks), and stops
        // doubling once doubling no longer pays (at most one step past 65 k).
        assert!(
            (36_000..=2 * 135_168).contains(&p.chunk),
            "chunk {}",
            p.chunk
        );
        let settled = p;
        let n = p.chunk;
        p = next_chunk(true, p, n, n, n as f64 / gpu_seconds(n));
        assert_eq!(p.chunk, settled.chunk, "settled chunks stay put");
        // A short last chunk changes nothing.
        assert_eq!(next_chunk(true, p, n, 10, 1.0), p);
        // A CPU device: 0.25 s of its speed, up or down.
        let c = ChunkPacing {
            chunk: 128,
            smaller_chunk_speed: 0.0,
        };
        assert_eq!(next_chunk(false, c, 128, 128, 400.0).chunk, 100);
        assert_eq!(next_chunk(false, c, 128, 128, 4000.0).chunk, 1000);
        assert_eq!(next_chunk(false, c, 128, 128, 0.1).chunk, 1);
    }
}
