//! Realtime deployment options (`[realtime]` in the config): CPU affinity, a `SCHED_FIFO`
//! priority and `mlockall` per process, applied by every process at start (in
//! [`crate::commands::services`], the start-up path all five share) before it opens its
//! services, so its later allocations and mappings are locked too.
//!
//! Everything is off by default. An option the machine does not grant (a CPU that does not
//! exist or is outside the process's cpuset, `EPERM` for `SCHED_FIFO` without root or
//! `RLIMIT_RTPRIO`, `mlockall` over `RLIMIT_MEMLOCK`) is a warning naming the process and what
//! it did not get, and the process runs without it; with `required = true` it is an error and
//! the process does not start.
//!
//! `mlockall` is `MCL_CURRENT | MCL_FUTURE | MCL_ONFAULT`: every page the process touches stays
//! resident, and the large, mostly untouched iceoryx2 segments are not populated to be locked.
//!
//! The options are set on the process's main thread (Linux scheduling and affinity are per
//! thread), so the threads it starts afterwards inherit them; the trace writer, started before,
//! stays at normal priority on every CPU. The loops of the five processes sleep on events with
//! timeouts and their solvers stop at their deadlines, so no thread spins at FIFO priority. The
//! backstop is the kernel's: since Linux 6.12 its fair server runs the normal tasks waiting on a
//! CPU ahead of every FIFO thread there, 50 ms of every second by default, and before it RT
//! throttling (`/proc/sys/kernel/sched_rt_runtime_us`) did. [`apply`] warns of both: of the fair
//! server when the process's CPUs are not isolated (those 50 ms are a stall of its deadlines),
//! and of a kernel without one whose RT throttling is off.

use serde::{Deserialize, Serialize};
use std::fmt::Write as _;

/// Allocations at least this large are mapped on their own, and unmapped when freed; smaller
/// ones stay in the heap (glibc's default threshold moves between 128 KiB and 32 MiB as the
/// process frees large blocks).
const MMAP_THRESHOLD: i32 = 32 << 20;

/// Keeps freed heap memory in the process for its next allocations instead of giving it back
/// to the kernel: glibc trims the top of the heap and unmaps large blocks as they are freed,
/// and a deadline stage pays for it twice, in the free and again in the page faults of the next
/// cycle. Measured on the planner with POMCP (`jumble bench-deadlines` with `[planner.pomdp]
/// solver = "pomcp"`): freeing a search tree took 0.1-3.3 ms between the solver's answer and
/// the published action, and 70 of 200 plans ended past the 200 ms budget (max 202.4 ms);
/// with this, none of 200 did. The price is that a process's heap stays at its high-water
/// mark. Every jumble command does this first; a no-op off glibc.
pub fn keep_freed_heap() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: mallopt takes two integers and changes allocator tuning only; it is called at
    // start-up, before any other thread exists.
    unsafe {
        // -1: never trim the heap's top. A fixed mmap threshold also stops glibc's dynamic one
        // from moving.
        libc::mallopt(libc::M_TRIM_THRESHOLD, -1);
        libc::mallopt(libc::M_MMAP_THRESHOLD, MMAP_THRESHOLD);
    }
}

/// The highest CPU index a config may name (the kernel's `cpu_set_t` holds 1024).
pub const MAX_CPU: usize = 1023;

/// `[realtime]`: the section of every process, and `mlockall` for all of them.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RealtimeConfig {
    /// Lock every process's memory (`mlockall(MCL_CURRENT | MCL_FUTURE | MCL_ONFAULT)`) unless
    /// its own section says otherwise.
    pub mlockall: bool,
    pub sensor: ProcessRealtime,
    pub sampler: ProcessRealtime,
    pub planner: ProcessRealtime,
    pub control: ProcessRealtime,
    pub hardware: ProcessRealtime,
}

/// `[realtime.<process>]`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ProcessRealtime {
    /// Run only on these CPUs (`sched_setaffinity`); empty: wherever the kernel chooses.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub cpus: Vec<usize>,
    /// `SCHED_FIFO` at this priority (1..=99); absent: the normal scheduler.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub priority: Option<u32>,
    /// Overrides `[realtime] mlockall` for this process.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub mlockall: Option<bool>,
    /// Refuse to start when an option asked for is not granted (else: a warning).
    pub required: bool,
}

/// What one process asks for, all sections resolved.
#[derive(Clone, Debug, PartialEq)]
pub struct Request {
    pub process: String,
    pub cpus: Vec<usize>,
    pub priority: Option<u32>,
    pub mlockall: bool,
    pub required: bool,
}

impl Request {
    /// Whether it asks for anything at all.
    pub fn asks(&self) -> bool {
        !self.cpus.is_empty() || self.priority.is_some() || self.mlockall
    }
}

impl RealtimeConfig {
    pub fn is_default(&self) -> bool {
        *self == RealtimeConfig::default()
    }

    /// The five sections with their process names, in the order of the process graph.
    pub fn sections(&self) -> [(&'static str, &ProcessRealtime); 5] {
        [
            ("sensor", &self.sensor),
            ("sampler", &self.sampler),
            ("planner", &self.planner),
            ("control", &self.control),
            ("hardware", &self.hardware),
        ]
    }

    /// What `process` asks for; nothing for a name that has no section.
    pub fn request(&self, process: &str) -> Request {
        let section = self
            .sections()
            .into_iter()
            .find(|(name, _)| *name == process)
            .map(|(_, s)| s.clone())
            .unwrap_or_default();
        Request {
            process: process.to_string(),
            mlockall: section.mlockall.unwrap_or(self.mlockall),
            cpus: section.cpus,
            priority: section.priority,
            required: section.required,
        }
    }

    /// The error names the section and the bad value. Whether a CPU exists is a question for
    /// the machine the process starts on ([`apply`], `jumble doctor`).
    pub fn validate(&self) -> anyhow::Result<()> {
        for (name, s) in self.sections() {
            let mut seen = std::collections::BTreeSet::new();
            for &cpu in &s.cpus {
                anyhow::ensure!(
                    cpu <= MAX_CPU,
                    "config [realtime.{name}] cpus: CPU {cpu} is beyond the largest index a \
                     CPU set holds ({MAX_CPU})"
                );
                anyhow::ensure!(
                    seen.insert(cpu),
                    "config [realtime.{name}] cpus: CPU {cpu} is listed twice"
                );
            }
            if let Some(p) = s.priority {
                anyhow::ensure!(
                    (1..=99).contains(&p),
                    "config [realtime.{name}] priority {p} must be a SCHED_FIFO priority in 1..=99"
                );
            }
        }
        Ok(())
    }
}

/// What a process got of its request.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Outcome {
    /// Each option granted, e.g. "CPUs [1]".
    pub granted: Vec<String>,
    /// Each option refused, and why.
    pub refused: Vec<String>,
}

/// The calling thread's CPU mask (the CPUs it may run on), ascending.
pub fn affinity() -> std::io::Result<Vec<usize>> {
    affinity_of(0)
}

/// The CPU mask of thread `tid` (a process's pid is its main thread; 0: the calling thread).
pub fn affinity_of(tid: i32) -> std::io::Result<Vec<usize>> {
    // SAFETY: cpu_set_t is plain data; sched_getaffinity writes at most its size into it.
    unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        if libc::sched_getaffinity(tid, std::mem::size_of::<libc::cpu_set_t>(), &mut set) != 0 {
            return Err(std::io::Error::last_os_error());
        }
        Ok((0..=MAX_CPU)
            .filter(|&c| libc::CPU_ISSET(c, &set))
            .collect())
    }
}

/// Run the calling thread only on `cpus`.
pub fn set_affinity(cpus: &[usize]) -> std::io::Result<()> {
    // SAFETY: as above; every index is at most MAX_CPU, inside the set (checked by validate
    // and again here).
    unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        for &c in cpus.iter().filter(|&&c| c <= MAX_CPU) {
            libc::CPU_SET(c, &mut set);
        }
        if libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set) != 0 {
            return Err(std::io::Error::last_os_error());
        }
    }
    Ok(())
}

/// The calling thread's scheduling policy and priority.
pub fn scheduler() -> (i32, i32) {
    scheduler_of(0)
}

/// Thread `tid`'s scheduling policy and priority (-1 for a thread that is gone).
pub fn scheduler_of(tid: i32) -> (i32, i32) {
    // SAFETY: plain syscalls with a valid out-pointer.
    unsafe {
        let policy = libc::sched_getscheduler(tid);
        let mut param: libc::sched_param = std::mem::zeroed();
        libc::sched_getparam(tid, &mut param);
        (policy, param.sched_priority)
    }
}

/// Put the calling thread under `policy` at `priority` (0 for `SCHED_OTHER`).
pub fn set_scheduler(policy: i32, priority: i32) -> std::io::Result<()> {
    let param = libc::sched_param {
        sched_priority: priority,
    };
    // SAFETY: pid 0 is the calling thread; param is a valid pointer.
    if unsafe { libc::sched_setscheduler(0, policy, &param) } != 0 {
        return Err(std::io::Error::last_os_error());
    }
    Ok(())
}

pub fn policy_name(policy: i32) -> &'static str {
    match policy {
        libc::SCHED_OTHER => "SCHED_OTHER",
        libc::SCHED_FIFO => "SCHED_FIFO",
        libc::SCHED_RR => "SCHED_RR",
        libc::SCHED_BATCH => "SCHED_BATCH",
        libc::SCHED_IDLE => "SCHED_IDLE",
        _ => "another policy",
    }
}

/// A resource limit's soft and hard values (`None`: unlimited).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
pub struct Limit {
    pub soft: Option<u64>,
    pub hard: Option<u64>,
}

pub fn limit(resource: libc::__rlimit_resource_t) -> std::io::Result<Limit> {
    let mut r = libc::rlimit {
        rlim_cur: 0,
        rlim_max: 0,
    };
    // SAFETY: a valid out-pointer.
    if unsafe { libc::getrlimit(resource, &mut r) } != 0 {
        return Err(std::io::Error::last_os_error());
    }
    let value = |v: libc::rlim_t| (v != libc::RLIM_INFINITY).then_some(v);
    Ok(Limit {
        soft: value(r.rlim_cur),
        hard: value(r.rlim_max),
    })
}

/// `/proc/sys/kernel/sched_rt_runtime_us` (-1: RT throttling off), if readable.
pub fn rt_runtime_us() -> Option<i64> {
    std::fs::read_to_string("/proc/sys/kernel/sched_rt_runtime_us")
        .ok()?
        .trim()
        .parse()
        .ok()
}

/// `/proc/sys/kernel/sched_rt_period_us`, if readable.
pub fn rt_period_us() -> Option<i64> {
    std::fs::read_to_string("/proc/sys/kernel/sched_rt_period_us")
        .ok()?
        .trim()
        .parse()
        .ok()
}

/// The kernel's release (`/proc/sys/kernel/osrelease`, "6.12.8-rt" ...), if readable.
pub fn kernel_release() -> Option<String> {
    std::fs::read_to_string("/proc/sys/kernel/osrelease")
        .ok()
        .map(|s| s.trim().to_string())
}

/// Whether a kernel of `release` has the fair server (Linux 6.12 and later): a deadline
/// reservation per CPU that runs the normal tasks waiting there ahead of every `SCHED_FIFO`
/// thread when they would starve, 50 ms of every second unless changed (it replaced RT
/// throttling, which `sched_rt_runtime_us` set before). `None` when the release does not parse.
pub fn has_fair_server(release: &str) -> Option<bool> {
    let mut numbers = release
        .split(|c: char| !c.is_ascii_digit())
        .map(str::parse::<u32>);
    let (major, minor) = (numbers.next()?.ok()?, numbers.next()?.ok()?);
    Some((major, minor) >= (6, 12))
}

/// The fair server's runtime and period on `cpu`, in ns, from debugfs; an error says why
/// they cannot be read (debugfs not mounted, or closed by the kernel's lockdown).
pub fn fair_server(cpu: usize) -> Result<(u64, u64), String> {
    let dir = format!("/sys/kernel/debug/sched/fair_server/cpu{cpu}");
    let read = |name: &str| -> Result<u64, String> {
        let path = format!("{dir}/{name}");
        let text = std::fs::read_to_string(&path).map_err(|e| match e.raw_os_error() {
            Some(libc::EPERM) => format!("{path}: not readable (the kernel's lockdown)"),
            _ => format!("{path}: {e} (is debugfs mounted?)"),
        })?;
        text.trim()
            .parse()
            .map_err(|_| format!("{path}: not a number: {:?}", text.trim()))
    };
    Ok((read("runtime")?, read("period")?))
}

/// The CPUs the kernel keeps normal tasks off (`isolcpus=`, `/sys/devices/system/cpu/isolated`).
pub fn isolated_cpus() -> Vec<usize> {
    std::fs::read_to_string("/sys/devices/system/cpu/isolated")
        .ok()
        .and_then(|text| {
            let text = text.trim();
            if text.is_empty() {
                Some(Vec::new())
            } else {
                parse_cpu_list(text)
            }
        })
        .unwrap_or_default()
}

/// The CPUs a process pinned to `cpus` (empty: any of `online`) shares with the normal tasks:
/// all of them but the `isolated` ones.
pub fn shared_with_normal_tasks(
    cpus: &[usize],
    online: &[usize],
    isolated: &[usize],
) -> Vec<usize> {
    let cpus = if cpus.is_empty() { online } else { cpus };
    cpus.iter()
        .copied()
        .filter(|c| !isolated.contains(c))
        .collect()
}

/// The CPUs online, from `/sys/devices/system/cpu/online` ("0-3,5"), else `sysconf`.
pub fn online_cpus() -> Vec<usize> {
    if let Ok(text) = std::fs::read_to_string("/sys/devices/system/cpu/online")
        && let Some(cpus) = parse_cpu_list(text.trim())
    {
        return cpus;
    }
    // SAFETY: sysconf has no preconditions.
    let n = unsafe { libc::sysconf(libc::_SC_NPROCESSORS_ONLN) };
    (0..usize::try_from(n).unwrap_or(1).max(1)).collect()
}

/// A device interrupt as `/proc/interrupts` counts it.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Interrupt {
    pub irq: u32,
    /// What raises it (the line's last column: the device or driver).
    pub device: String,
    /// (CPU, interrupts served there since boot), one per column of the header.
    pub per_cpu: Vec<(usize, u64)>,
}

/// The numbered (device) interrupts of a `/proc/interrupts` text. The per-CPU lines without a
/// number (LOC, RES, TLB ...) are left out: they cannot be routed elsewhere. A line that does
/// not parse is skipped.
pub fn parse_interrupts(text: &str) -> Vec<Interrupt> {
    let mut lines = text.lines();
    let Some(header) = lines.next() else {
        return Vec::new();
    };
    let cpus: Vec<usize> = header
        .split_whitespace()
        .filter_map(|c| c.strip_prefix("CPU")?.parse().ok())
        .collect();
    lines
        .filter_map(|line| {
            let (irq, rest) = line.trim_start().split_once(':')?;
            let irq = irq.parse().ok()?;
            let mut fields = rest.split_whitespace();
            let per_cpu = cpus
                .iter()
                .map(|&cpu| Some((cpu, fields.next()?.parse().ok()?)))
                .collect::<Option<Vec<_>>>()?;
            let device = fields.next_back().unwrap_or_default().to_string();
            Some(Interrupt {
                irq,
                device,
                per_cpu,
            })
        })
        .collect()
}

/// The machine's device interrupts (none when `/proc/interrupts` cannot be read).
pub fn interrupts() -> Vec<Interrupt> {
    std::fs::read_to_string("/proc/interrupts")
        .map(|text| parse_interrupts(&text))
        .unwrap_or_default()
}

/// The CPUs interrupt `irq` is delivered to now: its `effective_affinity_list`, else the
/// `smp_affinity_list` it may use.
pub fn interrupt_cpus(irq: u32) -> Option<Vec<usize>> {
    ["effective_affinity_list", "smp_affinity_list"]
        .iter()
        .find_map(|file| {
            let text = std::fs::read_to_string(format!("/proc/irq/{irq}/{file}")).ok()?;
            parse_cpu_list(text.trim())
        })
}

/// A kernel CPU list ("0-3,5") as indices; `None` when malformed.
pub fn parse_cpu_list(text: &str) -> Option<Vec<usize>> {
    let mut cpus = Vec::new();
    for part in text.split(',').filter(|p| !p.is_empty()) {
        match part.split_once('-') {
            Some((a, b)) => {
                let (a, b): (usize, usize) = (a.trim().parse().ok()?, b.trim().parse().ok()?);
                if a > b || b > MAX_CPU {
                    return None;
                }
                cpus.extend(a..=b);
            }
            None => cpus.push(part.trim().parse().ok()?),
        }
    }
    Some(cpus)
}

/// CPU indices as a kernel-style list: [0, 1, 2, 5] is "0-2,5".
pub fn format_cpu_list(cpus: &[usize]) -> String {
    let mut out = String::new();
    let mut k = 0;
    while k < cpus.len() {
        let start = cpus[k];
        let mut end = start;
        while k + 1 < cpus.len() && cpus[k + 1] == end + 1 {
            k += 1;
            end = cpus[k];
        }
        if !out.is_empty() {
            out.push(',');
        }
        if end == start {
            let _ = write!(out, "{start}");
        } else {
            let _ = write!(out, "{start}-{end}");
        }
        k += 1;
    }
    if out.is_empty() { "none".into() } else { out }
}

/// Why `SCHED_FIFO` at `priority` was refused, in words.
pub(crate) fn fifo_refusal(priority: u32, err: &std::io::Error) -> String {
    let rtprio = limit(libc::RLIMIT_RTPRIO)
        .ok()
        .and_then(|l| l.soft)
        .map_or("unlimited".into(), |v| v.to_string());
    match err.raw_os_error() {
        Some(libc::EPERM) => format!(
            "SCHED_FIFO priority {priority}: not permitted (EPERM; RLIMIT_RTPRIO is {rtprio}: \
             run as root, give the binary CAP_SYS_NICE, or raise `rtprio` in \
             /etc/security/limits.conf)"
        ),
        _ => format!("SCHED_FIFO priority {priority}: {err}"),
    }
}

fn mlockall_refusal(err: &std::io::Error) -> String {
    let memlock = limit(libc::RLIMIT_MEMLOCK)
        .ok()
        .and_then(|l| l.soft)
        .map_or("unlimited".into(), |v| format!("{} KiB", v / 1024));
    format!(
        "mlockall: {err} (RLIMIT_MEMLOCK is {memlock}: run as root, give the binary \
         CAP_IPC_LOCK, or raise `memlock` in /etc/security/limits.conf)"
    )
}

/// Try `SCHED_FIFO` at `priority` on a throwaway thread (which restores its policy before it
/// ends): whether this process may use it, without changing any thread that stays.
pub fn probe_fifo(priority: u32) -> Result<(), String> {
    let outcome = std::thread::spawn(move || {
        let before = scheduler();
        let result = set_scheduler(libc::SCHED_FIFO, priority as i32);
        if result.is_ok() {
            let _ = set_scheduler(before.0, before.1);
        }
        result.map_err(|e| fifo_refusal(priority, &e))
    })
    .join();
    outcome.unwrap_or_else(|_| Err("the probe thread panicked".into()))
}

/// Try `mlockall(MCL_CURRENT)` and undo it at once.
pub fn probe_mlockall() -> Result<(), String> {
    // SAFETY: mlockall/munlockall take flags only; undone at once.
    unsafe {
        if libc::mlockall(libc::MCL_CURRENT) != 0 {
            return Err(mlockall_refusal(&std::io::Error::last_os_error()));
        }
        libc::munlockall();
    }
    Ok(())
}

/// The CPUs of `cpus` that are not in `granted`.
fn missing_cpus(cpus: &[usize], granted: &[usize]) -> Vec<usize> {
    cpus.iter()
        .copied()
        .filter(|c| !granted.contains(c))
        .collect()
}

fn cpu_refusal(missing: &[usize]) -> String {
    let which = missing
        .iter()
        .map(|c| format!("CPU {c}"))
        .collect::<Vec<_>>()
        .join(", ");
    format!(
        "{which}: not on this machine or outside the CPUs its cgroup allows this process \
         (`jumble doctor` lists the CPUs here)"
    )
}

/// Runs the calling thread on `cpus` and reads the mask back, which is the kernel's answer:
/// it keeps the CPUs the process's cpuset allows, and refuses a mask with none (`EINVAL`). The
/// mask the process inherited does not limit what it may ask for, so processes started by a
/// launcher under `taskset` still get their own sections. On a shortfall the previous mask is
/// restored and the error names the CPUs missing; `keep = false` restores it in any case
/// (a probe).
pub(crate) fn pin(cpus: &[usize], keep: bool) -> Result<(), String> {
    let before = affinity().map_err(|e| format!("CPU affinity: {e}"))?;
    let got = match set_affinity(cpus) {
        Ok(()) => affinity().map_err(|e| format!("CPU affinity: {e}"))?,
        Err(e) if e.raw_os_error() == Some(libc::EINVAL) => Vec::new(),
        Err(e) => {
            return Err(format!(
                "CPUs {}: sched_setaffinity: {e}",
                format_cpu_list(cpus)
            ));
        }
    };
    let missing = missing_cpus(cpus, &got);
    if !missing.is_empty() || !keep {
        let _ = set_affinity(&before);
    }
    if missing.is_empty() {
        Ok(())
    } else {
        Err(cpu_refusal(&missing))
    }
}

/// The kernel's guard against FIFO threads that never sleep, as it bears on `request`'s
/// process: the fair server's stalls where normal tasks may wait on its CPUs, or no guard.
fn warn_of_the_backstop(request: &Request) {
    match kernel_release().as_deref().and_then(has_fair_server) {
        Some(true) => {
            let shared = shared_with_normal_tasks(&request.cpus, &online_cpus(), &isolated_cpus());
            if !shared.is_empty() {
                tracing::warn!(
                    process = %request.process,
                    "realtime: normal tasks waiting on CPUs {} run ahead of this process, 50 ms of \
                     every second by default (the kernel's fair server, Linux 6.12+): keep other \
                     work off them (isolcpus=, a cpuset, taskset) or its deadlines stall",
                    format_cpu_list(&shared)
                );
            }
        }
        _ if rt_runtime_us() == Some(-1) => tracing::warn!(
            process = %request.process,
            "realtime: the kernel's RT throttling is off (sched_rt_runtime_us = -1): a FIFO \
             thread that never sleeps would starve the other tasks"
        ),
        _ => {}
    }
}

/// [`pin`], its answer recorded in `out`.
fn pin_into(out: &mut Outcome, cpus: &[usize], keep: bool) {
    match pin(cpus, keep) {
        Ok(()) => out.granted.push(format!("CPUs {}", format_cpu_list(cpus))),
        Err(why) => out.refused.push(why),
    }
}

/// What `request` would get here, without applying it: the same checks as [`apply`], with
/// `SCHED_FIFO` and `mlockall` tried and undone (`jumble doctor`).
pub fn predict(request: &Request) -> Outcome {
    let mut out = Outcome::default();
    if !request.cpus.is_empty() {
        pin_into(&mut out, &request.cpus, false);
    }
    if let Some(p) = request.priority {
        match probe_fifo(p) {
            Ok(()) => out.granted.push(format!("SCHED_FIFO {p}")),
            Err(why) => out.refused.push(why),
        }
    }
    if request.mlockall {
        match probe_mlockall() {
            Ok(()) => out.granted.push("mlockall".into()),
            Err(why) => out.refused.push(why),
        }
    }
    out
}

/// Apply `request` to the calling thread (affinity, FIFO) and the process (`mlockall`), log
/// what was granted, and warn about what was not; an error when something was refused and the
/// request is `required`.
pub fn apply(request: &Request) -> anyhow::Result<Outcome> {
    let mut out = Outcome::default();
    if !request.asks() {
        return Ok(out);
    }
    if !request.cpus.is_empty() {
        pin_into(&mut out, &request.cpus, true);
    }
    if let Some(p) = request.priority {
        match set_scheduler(libc::SCHED_FIFO, p as i32) {
            Ok(()) => {
                out.granted.push(format!("SCHED_FIFO {p}"));
                warn_of_the_backstop(request);
            }
            Err(e) => out.refused.push(fifo_refusal(p, &e)),
        }
    }
    if request.mlockall {
        // SAFETY: flags only.
        // MCL_ONFAULT: a page is locked when first touched, not populated up front. iceoryx2
        // maps its segments for the worst case (gigabytes for the camera and belief services
        // here), and locking them whole would take that much RAM for pages never used.
        let flags = libc::MCL_CURRENT | libc::MCL_FUTURE | libc::MCL_ONFAULT;
        if unsafe { libc::mlockall(flags) } == 0 {
            out.granted.push("mlockall".into());
            // SAFETY: geteuid has no preconditions.
            let root = unsafe { libc::geteuid() } == 0;
            if let Some(soft) = limit(libc::RLIMIT_MEMLOCK).ok().and_then(|l| l.soft)
                && !root
            {
                tracing::warn!(
                    process = %request.process,
                    "realtime: memory locked under RLIMIT_MEMLOCK {} KiB: an allocation or \
                     mapping beyond it will fail; raise `memlock` for this user",
                    soft / 1024
                );
            }
        } else {
            out.refused
                .push(mlockall_refusal(&std::io::Error::last_os_error()));
        }
    }
    let process = &request.process;
    if !out.refused.is_empty() && request.required {
        anyhow::bail!(
            "the {process} process did not get its realtime options ([realtime.{process}] \
             required = true): {}",
            out.refused.join("; ")
        );
    }
    if !out.granted.is_empty() {
        tracing::info!(process = %process, granted = %out.granted.join(", "), "realtime: applied");
    }
    for why in &out.refused {
        tracing::warn!(
            process = %process,
            "realtime: the {process} process did not get {why}; it runs without it \
             (required = true would stop it instead)"
        );
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn request(cpus: Vec<usize>, priority: Option<u32>, required: bool) -> Request {
        Request {
            process: "planner".into(),
            cpus,
            priority,
            mlockall: false,
            required,
        }
    }

    /// Runs `f` on a thread of its own, so a test's scheduling changes never outlive it.
    fn on_thread<T: Send + 'static>(f: impl FnOnce() -> T + Send + 'static) -> T {
        std::thread::spawn(f).join().expect("test thread")
    }

    #[test]
    fn a_pinned_or_floating_process_shares_its_cpus_but_the_isolated_ones() {
        let online = [0, 1, 2, 3];
        assert_eq!(shared_with_normal_tasks(&[1], &online, &[]), [1]);
        assert_eq!(shared_with_normal_tasks(&[1, 2], &online, &[2, 3]), [1]);
        assert!(shared_with_normal_tasks(&[3], &online, &[2, 3]).is_empty());
        // Unpinned: every online CPU the kernel does not keep normal tasks off.
        assert_eq!(shared_with_normal_tasks(&[], &online, &[3]), [0, 1, 2]);
    }

    #[test]
    fn the_fair_server_came_with_linux_6_12() {
        for (release, has) in [
            ("6.12.0", Some(true)),
            ("6.12.8-rt", Some(true)),
            ("7.3.0-fc-v793", Some(true)),
            ("6.11.9", Some(false)),
            ("5.15.0-91-generic", Some(false)),
            ("6", None),
            ("weird", None),
        ] {
            assert_eq!(has_fair_server(release), has, "{release}");
        }
    }

    #[test]
    fn the_config_parses_resolves_and_refuses_bad_values_naming_them() {
        let c: RealtimeConfig = toml::from_str(
            "mlockall = true\n[planner]\ncpus = [1]\npriority = 80\nrequired = true\n\
             [sensor]\nmlockall = false\n",
        )
        .expect("parse");
        c.validate().expect("valid");
        let planner = c.request("planner");
        assert_eq!(planner.cpus, [1]);
        assert_eq!(planner.priority, Some(80));
        assert!(planner.mlockall && planner.required && planner.asks());
        assert!(
            !c.request("sensor").mlockall,
            "a section overrides mlockall"
        );
        assert!(c.request("control").mlockall, "the section's default");
        assert!(!RealtimeConfig::default().request("planner").asks());

        for (text, expect) in [
            ("[planner]\npriority = 0\n", "[realtime.planner] priority 0"),
            (
                "[sampler]\npriority = 100\n",
                "[realtime.sampler] priority 100",
            ),
            (
                "[control]\ncpus = [1, 1]\n",
                "[realtime.control] cpus: CPU 1",
            ),
            (
                "[hardware]\ncpus = [5000]\n",
                "[realtime.hardware] cpus: CPU 5000",
            ),
        ] {
            let c: RealtimeConfig = toml::from_str(text).expect(text);
            let e = c.validate().expect_err(text).to_string();
            assert!(e.contains(expect), "{text}: {e}");
        }
        assert!(toml::from_str::<RealtimeConfig>("[planner]\ncpu = [1]\n").is_err());
        assert!(toml::from_str::<RealtimeConfig>("[viewer]\npriority = 3\n").is_err());
        assert!(toml::from_str::<RealtimeConfig>("[planner]\npriority = -3\n").is_err());
    }

    #[test]
    fn device_interrupts_parse_from_proc_interrupts_and_the_rest_is_skipped() {
        let text = "            CPU0       CPU1       \n\
                    \x20 36:          0      86582  PCI-MSIX-0000:00:02.0    1-edge      virtio1-req.0\n\
                    \x20  1:         9          0   IO-APIC   1-edge      i8042\n\
                    \x20 LOC:     296160     294530  Local timer interrupts\n\
                    \x20 ERR:          0\n\
                    \x20 40:         12\n";
        let irqs = parse_interrupts(text);
        assert_eq!(
            irqs,
            [
                Interrupt {
                    irq: 36,
                    device: "virtio1-req.0".into(),
                    per_cpu: vec![(0, 0), (1, 86582)],
                },
                Interrupt {
                    irq: 1,
                    device: "i8042".into(),
                    per_cpu: vec![(0, 9), (1, 0)],
                },
            ]
        );
        assert!(parse_interrupts("").is_empty());
    }

    #[test]
    fn cpu_lists_parse_and_format_like_the_kernels() {
        assert_eq!(parse_cpu_list("0-2,5"), Some(vec![0, 1, 2, 5]));
        assert_eq!(parse_cpu_list("0"), Some(vec![0]));
        assert_eq!(parse_cpu_list("2-1"), None);
        assert_eq!(parse_cpu_list("x"), None);
        assert_eq!(format_cpu_list(&[0, 1, 2, 5]), "0-2,5");
        assert_eq!(format_cpu_list(&[1]), "1");
        assert_eq!(format_cpu_list(&[]), "none");
    }

    #[test]
    fn affinity_to_cpu_0_is_applied_to_the_calling_thread() {
        let (outcome, mask) = on_thread(|| {
            let outcome = apply(&request(vec![0], None, true)).expect("CPU 0 exists");
            (outcome, affinity().expect("mask"))
        });
        assert_eq!(outcome.granted, ["CPUs 0"]);
        assert!(outcome.refused.is_empty());
        assert_eq!(mask, [0]);
    }

    #[test]
    fn a_cpu_that_does_not_exist_is_an_error_when_required_and_a_warning_otherwise() {
        let err = on_thread(|| apply(&request(vec![MAX_CPU], None, true)))
            .expect_err("CPU 1023 does not exist here");
        let e = err.to_string();
        assert!(
            e.contains("planner") && e.contains("CPU 1023") && e.contains("required"),
            "{e}"
        );
        let (outcome, mask) = on_thread(|| {
            let before = affinity().expect("mask");
            let outcome = apply(&request(vec![MAX_CPU], None, false)).expect("a warning");
            (outcome, before == affinity().expect("mask"))
        });
        assert!(outcome.granted.is_empty());
        assert!(outcome.refused[0].contains("CPU 1023"), "{outcome:?}");
        assert!(mask, "the mask is left as it was");
    }

    #[test]
    fn a_narrow_inherited_mask_does_not_limit_what_a_section_gets() {
        let all = affinity().expect("mask");
        let (Some(&first), Some(&last)) = (all.first(), all.last()) else {
            panic!("no CPU in the mask");
        };
        let (outcome, mask) = on_thread(move || {
            // As under `taskset -c FIRST`: the thread starts narrowed, then asks for LAST.
            set_affinity(&[first]).expect("narrow");
            let outcome = apply(&request(vec![last], None, true)).expect("LAST is allowed");
            (outcome, affinity().expect("mask"))
        });
        assert_eq!(outcome.granted, [format!("CPUs {last}")]);
        assert_eq!(mask, [last]);
    }

    /// As root (or with CAP_SYS_NICE / RLIMIT_RTPRIO) the thread runs SCHED_FIFO afterwards;
    /// elsewhere the refusal is a warning, and an error when required.
    #[test]
    fn fifo_is_applied_when_permitted_and_refused_clearly_when_not() {
        let permitted = probe_fifo(10).is_ok();
        let (result, policy) = on_thread(|| {
            let result = apply(&request(Vec::new(), Some(10), false));
            let policy = scheduler();
            let _ = set_scheduler(libc::SCHED_OTHER, 0);
            (result, policy)
        });
        let outcome = result.expect("never an error when not required");
        if permitted {
            assert_eq!(outcome.granted, ["SCHED_FIFO 10"]);
            assert_eq!(policy, (libc::SCHED_FIFO, 10));
        } else {
            assert!(outcome.refused[0].contains("SCHED_FIFO priority 10"));
            assert_eq!(policy.0, libc::SCHED_OTHER);
            let err = on_thread(|| apply(&request(Vec::new(), Some(10), true)));
            assert!(err.is_err());
        }
        // The probe left this thread as it was.
        assert_eq!(scheduler().0, libc::SCHED_OTHER);
    }

    #[test]
    fn mlockall_is_applied_or_refused_and_undone() {
        let permitted = probe_mlockall().is_ok();
        let outcome = on_thread(move || {
            let mut r = request(Vec::new(), None, false);
            r.mlockall = true;
            let outcome = apply(&r).expect("not required");
            // SAFETY: undo the lock for the rest of the test binary.
            unsafe { libc::munlockall() };
            outcome
        });
        if permitted {
            assert_eq!(outcome.granted, ["mlockall"]);
        } else {
            assert!(outcome.refused[0].starts_with("mlockall"));
        }
    }
}
