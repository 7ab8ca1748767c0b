//! OpenCL runtime (loaded at run time through `opencl3`'s dynamic loader, so the binary runs where
//! no OpenCL is installed): device discovery and choice, program assembly and build with a binary
//! cache, and build logs mapped back to the snippet files.

pub mod layout;
pub mod micro;
pub mod program;

use opencl3::context::Context;
use opencl3::device::{CL_DEVICE_TYPE_ALL, CL_DEVICE_TYPE_CPU, CL_DEVICE_TYPE_GPU, Device};
use opencl3::platform::get_platforms;

#[derive(Debug, thiserror::Error)]
pub enum ClError {
    #[error(
        "no OpenCL runtime could be loaded (install an ICD loader and a driver, e.g. pocl-opencl-icd)"
    )]
    NoRuntime,
    #[error("no OpenCL device fits: {0}")]
    NoDevice(String),
    #[error("OpenCL {what} failed: {code} ({name})", name = opencl3::error_codes::ClError(*code))]
    Api { what: String, code: i32 },
    #[error("OpenCL program build failed on {device}:\n{log}")]
    Build { device: String, log: String },
    #[error("material '{0}' has no OpenCL snippet: the OpenCL gather cannot render this scene")]
    Unsupported(String),
    #[error("{0}")]
    Memory(String),
}

pub type ClResult<T> = Result<T, ClError>;

pub(crate) fn api<T>(what: &str, r: Result<T, opencl3::error_codes::ClError>) -> ClResult<T> {
    r.map_err(|e| ClError::Api {
        what: what.into(),
        code: e.0,
    })
}

/// Where the micro gather runs.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DeviceChoice {
    /// GPU if any, else an OpenCL CPU device, else pure Rust.
    Auto,
    Gpu,
    OpenClCpu,
    /// Every OpenCL device, GPUs and CPUs, sharing the batch by measured speed.
    All,
    Cpu,
}

impl std::str::FromStr for DeviceChoice {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "auto" => Ok(DeviceChoice::Auto),
            "gpu" => Ok(DeviceChoice::Gpu),
            "opencl-cpu" => Ok(DeviceChoice::OpenClCpu),
            "all" => Ok(DeviceChoice::All),
            "cpu" => Ok(DeviceChoice::Cpu),
            _ => Err(format!(
                "unknown device '{s}' (auto, gpu, opencl-cpu, all, cpu)"
            )),
        }
    }
}

impl std::fmt::Display for DeviceChoice {
    /// The flag's own word (`--device gpu`), as a user typed it.
    fn fmt(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
        f.write_str(match self {
            DeviceChoice::Auto => "auto",
            DeviceChoice::Gpu => "gpu",
            DeviceChoice::OpenClCpu => "opencl-cpu",
            DeviceChoice::All => "all",
            DeviceChoice::Cpu => "cpu",
        })
    }
}

#[derive(Clone, Debug)]
pub struct DeviceInfo {
    /// Position in the global list (`--cl-device INDEX`).
    pub index: usize,
    pub platform: String,
    pub name: String,
    pub is_gpu: bool,
    pub compute_units: u32,
    pub global_mem: u64,
    pub max_alloc: u64,
    pub local_mem: u64,
    pub version: String,
    pub driver: String,
    pub id: opencl3::types::cl_device_id,
}

// Device ids are plain handles, valid for the process lifetime.
unsafe impl Send for DeviceInfo {}
unsafe impl Sync for DeviceInfo {}

/// Some OpenCL implementations (PoCL 3 among them) crash when programs are built or contexts
/// created from several threads at once: the library serialises those calls.
pub static BUILD_LOCK: std::sync::Mutex<()> = std::sync::Mutex::new(());

pub fn runtime_available() -> bool {
    cl3::is_opencl_runtime_available()
}

/// Reported by the ICD loader when no driver registered a platform.
const CL_PLATFORM_NOT_FOUND_KHR: i32 = -1001;

/// Every OpenCL device of every platform, GPUs and CPUs.
pub fn list_devices() -> ClResult<Vec<DeviceInfo>> {
    let _guard = BUILD_LOCK.lock().unwrap_or_else(|e| e.into_inner());
    if !runtime_available() {
        return Err(ClError::NoRuntime);
    }
    let mut out = vec![];
    let platforms = match get_platforms() {
        // The ICD loader found no platform (no driver installed): no device, not a failure.
        Err(e) if e.0 == CL_PLATFORM_NOT_FOUND_KHR => vec![],
        r => api("clGetPlatformIDs", r)?,
    };
    for p in platforms {
        let pname = p.name().unwrap_or_default();
        let Ok(ids) = p.get_devices(CL_DEVICE_TYPE_ALL) else {
            continue;
        };
        for id in ids {
            let d = Device::new(id);
            let ty = d.dev_type().unwrap_or(0);
            out.push(DeviceInfo {
                index: out.len(),
                platform: pname.clone(),
                name: d.name().unwrap_or_default().trim().to_string(),
                is_gpu: ty & CL_DEVICE_TYPE_GPU != 0,
                compute_units: d.max_compute_units().unwrap_or(0),
                global_mem: d.global_mem_size().unwrap_or(0),
                max_alloc: d.max_mem_alloc_size().unwrap_or(0),
                local_mem: d.local_mem_size().unwrap_or(0),
                version: d.version().unwrap_or_default(),
                driver: d.driver_version().unwrap_or_default(),
                id,
            });
            let _ = CL_DEVICE_TYPE_CPU;
        }
    }
    Ok(out)
}

/// The devices a choice selects, from [`list_devices`]: see [`choose`].
pub fn select(choice: DeviceChoice, index: Option<usize>) -> ClResult<Vec<DeviceInfo>> {
    let all = list_devices()?;
    let kinds: Vec<_> = all
        .iter()
        .map(|d| {
            let kind = if d.is_gpu {
                DeviceKind::Gpu
            } else {
                DeviceKind::Cpu
            };
            (kind, d.name.as_str())
        })
        .collect();
    Ok(choose(&kinds, choice, index)?
        .into_iter()
        .map(|i| all[i].clone())
        .collect())
}

/// What [`choose`] goes by: a GPU, or any other device (CPU, accelerator).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DeviceKind {
    Gpu,
    Cpu,
}

/// Positions in `devices` (kind and name of each, in `--list-devices` order) that a choice
/// selects: `Gpu` = every GPU; `OpenClCpu` = the first CPU device; `Auto` = the GPUs, else the
/// first CPU device; `All` = every device; an explicit `index` picks exactly that device. None
/// is an error (for `Auto`, the caller's cue to gather in pure Rust). Kept apart from the device
/// query so the order can be tested without the devices.
pub fn choose(
    devices: &[(DeviceKind, &str)],
    choice: DeviceChoice,
    index: Option<usize>,
) -> ClResult<Vec<usize>> {
    if let Some(i) = index {
        let &(kind, name) = devices
            .get(i)
            .ok_or_else(|| ClError::NoDevice(format!("--cl-device {i}: no such device")))?;
        let is_gpu = kind == DeviceKind::Gpu;
        // A device of the other kind than `--device` names: the two flags contradict.
        let wrong = match choice {
            DeviceChoice::Gpu => !is_gpu,
            DeviceChoice::OpenClCpu => is_gpu,
            _ => false,
        };
        if wrong {
            return Err(ClError::NoDevice(format!(
                "--cl-device {i} is {name} ({}), not what --device {choice} asks for",
                if is_gpu { "a GPU" } else { "a CPU device" }
            )));
        }
        return Ok(vec![i]);
    }
    let of = |k: DeviceKind| (0..devices.len()).filter(move |&i| devices[i].0 == k);
    let gpus: Vec<_> = of(DeviceKind::Gpu).collect();
    let cpu: Vec<_> = of(DeviceKind::Cpu).take(1).collect();
    let pick = match choice {
        DeviceChoice::Gpu => gpus,
        DeviceChoice::OpenClCpu => cpu,
        DeviceChoice::Auto => {
            if gpus.is_empty() {
                cpu
            } else {
                gpus
            }
        }
        DeviceChoice::All => (0..devices.len()).collect(),
        DeviceChoice::Cpu => vec![],
    };
    if pick.is_empty() {
        return Err(ClError::NoDevice(format!("--device {choice}")));
    }
    Ok(pick)
}

/// A context with one device, for building and running on it.
pub struct ClDevice {
    pub info: DeviceInfo,
    pub context: Context,
}

impl ClDevice {
    pub fn open(info: DeviceInfo) -> ClResult<Self> {
        let _guard = BUILD_LOCK.lock().unwrap_or_else(|e| e.into_inner());
        let context = api(
            "clCreateContext",
            Context::from_device(&Device::new(info.id)),
        )?;
        Ok(ClDevice { info, context })
    }
}

/// Text of `--list-devices`.
pub fn describe_devices() -> String {
    match list_devices() {
        Err(e) => format!("OpenCL: {e}\n"),
        Ok(v) if v.is_empty() => "OpenCL: runtime loaded, but no platform offers a device (install a driver, e.g. pocl-opencl-icd)\n".into(),
        Ok(v) => {
            let mut s = String::new();
            for d in v {
                s.push_str(&format!(
                    "[{}] {} — {} ({}), {} compute units, {:.1} GiB global (max alloc {:.1} GiB), {} KiB local, {}, driver {}\n",
                    d.index,
                    d.name,
                    d.platform,
                    if d.is_gpu { "GPU" } else { "CPU" },
                    d.compute_units,
                    d.global_mem as f64 / (1u64 << 30) as f64,
                    d.max_alloc as f64 / (1u64 << 30) as f64,
                    d.local_mem / 1024,
                    d.version.trim(),
                    d.driver.trim()
                ));
            }
            s
        }
    }
}

#[cfg(test)]
mod tests {
    use super::DeviceKind::{Cpu, Gpu};
    use super::*;

    /// The positions chosen, or the error's text.
    fn pick(
        devices: &[(DeviceKind, &str)],
        choice: DeviceChoice,
        index: Option<usize>,
    ) -> Result<Vec<usize>, String> {
        choose(devices, choice, index).map_err(|e| e.to_string())
    }

    #[test]
    fn device_choice_order() {
        let mixed = [(Cpu, "pocl"), (Gpu, "gpu0"), (Gpu, "gpu1"), (Cpu, "cpu2")];
        // Auto prefers every GPU to the CPU device listed first.
        assert_eq!(pick(&mixed, DeviceChoice::Auto, None), Ok(vec![1, 2]));
        assert_eq!(pick(&mixed, DeviceChoice::Gpu, None), Ok(vec![1, 2]));
        // The first CPU device only.
        assert_eq!(pick(&mixed, DeviceChoice::OpenClCpu, None), Ok(vec![0]));
        assert_eq!(pick(&mixed, DeviceChoice::All, None), Ok(vec![0, 1, 2, 3]));
        // Without a GPU, Auto takes the first CPU device.
        let cpus = [(Cpu, "pocl"), (Cpu, "other")];
        assert_eq!(pick(&cpus, DeviceChoice::Auto, None), Ok(vec![0]));
        assert_eq!(pick(&cpus[..1], DeviceChoice::Auto, None), Ok(vec![0]));
        assert_eq!(pick(&cpus, DeviceChoice::All, None), Ok(vec![0, 1]));
        let none = "no OpenCL device fits: --device";
        assert_eq!(
            pick(&cpus, DeviceChoice::Gpu, None),
            Err(format!("{none} gpu"))
        );
        // Without any device, Auto is an error too: the gather runs in pure Rust.
        for c in [
            DeviceChoice::Auto,
            DeviceChoice::OpenClCpu,
            DeviceChoice::All,
        ] {
            assert_eq!(pick(&[], c, None), Err(format!("{none} {c}")));
        }
        // `--device cpu` asks for no OpenCL device.
        assert_eq!(
            pick(&mixed, DeviceChoice::Cpu, None),
            Err(format!("{none} cpu"))
        );
    }

    #[test]
    fn an_explicit_index_picks_one_device_of_the_kind_asked_for() {
        let mixed = [(Cpu, "pocl"), (Gpu, "gpu0")];
        for c in [DeviceChoice::Auto, DeviceChoice::All] {
            assert_eq!(pick(&mixed, c, Some(0)), Ok(vec![0]));
            assert_eq!(pick(&mixed, c, Some(1)), Ok(vec![1]));
        }
        assert_eq!(pick(&mixed, DeviceChoice::Gpu, Some(1)), Ok(vec![1]));
        assert_eq!(pick(&mixed, DeviceChoice::OpenClCpu, Some(0)), Ok(vec![0]));
        assert_eq!(
            pick(&mixed, DeviceChoice::Gpu, Some(0)),
            Err("no OpenCL device fits: --cl-device 0 is pocl (a CPU device), not what --device gpu asks for".into())
        );
        assert_eq!(
            pick(&mixed, DeviceChoice::OpenClCpu, Some(1)),
            Err("no OpenCL device fits: --cl-device 1 is gpu0 (a GPU), not what --device opencl-cpu asks for".into())
        );
        assert_eq!(
            pick(&mixed, DeviceChoice::Auto, Some(2)),
            Err("no OpenCL device fits: --cl-device 2: no such device".into())
        );
    }
}
