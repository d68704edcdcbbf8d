//! Measures what a stack's topics occupy under /dev/shm: apparent size (what iceoryx2 maps,
//! sized for the worst case) and resident size (pages touched so far).
//!
//! One process plays a driver, `CONTROLLERS` controllers, a logger (16 384 ticks deep, on the
//! driver's tick log and the references) and a monitor, runs `TICKS` ticks, then prints the totals; with `--mlock` it then locks all its
//! memory, as a real-time process with `mlockall` would, and prints them again; `--onfault`
//! does the same with `MCL_ONFAULT`, which locks only pages already touched.
//!
//! `cargo run -p r4-bus --release --example shm_footprint -- [CONTROLLERS] [TICKS]
//! [--mlock|--onfault]`

use std::os::unix::fs::MetadataExt;

use r4_bus::{
    Bus, Command, DriverStatus, Reference, State, TICKS_PER_LOG, TickLog, TickRecord, Truth,
};

/// The iceoryx2 files under /dev/shm this process maps, by kind: (kind, apparent, resident).
fn shm_usage() -> Vec<(String, u64, u64)> {
    let maps = std::fs::read_to_string("/proc/self/maps").unwrap();
    let mut files: Vec<&str> = maps
        .lines()
        .filter_map(|l| l.split_whitespace().nth(5))
        .filter(|p| p.starts_with("/dev/shm/iox2_"))
        .collect();
    files.sort_unstable();
    files.dedup();
    let mut by_kind: Vec<(String, u64, u64)> = Vec::new();
    for path in files {
        let kind = path.rsplit('.').next().unwrap_or("?").to_string();
        let Ok(meta) = std::fs::metadata(path) else {
            continue;
        };
        let (apparent, resident) = (meta.len(), meta.blocks() * 512);
        match by_kind.iter_mut().find(|(k, _, _)| *k == kind) {
            Some(e) => {
                e.1 += apparent;
                e.2 += resident;
            }
            None => by_kind.push((kind, apparent, resident)),
        }
    }
    by_kind.sort();
    by_kind
}

fn print(title: &str, usage: &[(String, u64, u64)]) {
    let mb = |b: u64| b as f64 / 1e6;
    println!("{title}");
    let (mut ta, mut tr) = (0, 0);
    for (kind, a, r) in usage {
        println!(
            "  {kind:<12} apparent {:>8.1} MB  resident {:>7.1} MB",
            mb(*a),
            mb(*r)
        );
        ta += a;
        tr += r;
    }
    println!(
        "  {:<12} apparent {:>8.1} MB  resident {:>7.1} MB",
        "total",
        mb(ta),
        mb(tr)
    );
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let controllers: usize = args.first().and_then(|a| a.parse().ok()).unwrap_or(2);
    let ticks: u64 = args.get(1).and_then(|a| a.parse().ok()).unwrap_or(20_000);
    let mlock = args.iter().any(|a| a == "--mlock");
    let onfault = args.iter().any(|a| a == "--onfault");
    let ns = format!("shm-{}", std::process::id());

    let driver = Bus::open(&ns, "driver").unwrap();
    let mut state = driver.publisher::<State>().unwrap();
    let mut truth = driver.publisher::<Truth>().unwrap();
    let mut status = driver.publisher::<DriverStatus>().unwrap();
    let mut tick_log = driver.publisher::<TickLog>().unwrap();
    let mut batch = Box::<TickLog>::default();
    let mut commands_in = driver.subscriber::<Command>(2).unwrap();
    let trajectory = Bus::open(&ns, "trajectory").unwrap();
    let mut reference = trajectory.publisher::<Reference>().unwrap();

    let ctl_buses: Vec<Bus> = (0..controllers)
        .map(|i| Bus::open(&ns, &format!("controller/c{i}")).unwrap())
        .collect();
    let mut ctl: Vec<_> = ctl_buses
        .iter()
        .map(|b| {
            (
                b.publisher::<Command>().unwrap(),
                b.subscriber::<State>(2).unwrap(),
                b.subscriber::<Reference>(4096).unwrap(),
            )
        })
        .collect();

    let logger = Bus::open(&ns, "logger").unwrap();
    let deep = 16_384;
    let mut log_ticks = logger.subscriber::<TickLog>(deep / TICKS_PER_LOG).unwrap();
    let mut log_ref = logger.subscriber::<Reference>(deep).unwrap();
    let mut log_status = logger.subscriber::<DriverStatus>(32).unwrap();
    let monitor = Bus::open(&ns, "monitor").unwrap();
    let mut mon_ticks = monitor.subscriber::<TickLog>(256).unwrap();
    let mut mon_status = monitor.subscriber::<DriverStatus>(16).unwrap();

    for k in 0..ticks {
        state
            .send(&State {
                tick: k,
                ..Default::default()
            })
            .unwrap();
        truth
            .send(&Truth {
                tick: k,
                ..Default::default()
            })
            .unwrap();
        reference
            .send(&Reference {
                tick: k + 2000,
                ..Default::default()
            })
            .unwrap();
        for (cmd, st, rf) in ctl.iter_mut() {
            st.drain(|_| {}).unwrap();
            rf.drain(|_| {}).unwrap();
            cmd.send(&Command {
                tick: k,
                ..Default::default()
            })
            .unwrap();
        }
        commands_in.drain(|_| {}).unwrap();
        batch.records[k as usize % TICKS_PER_LOG] = TickRecord {
            state: State {
                tick: k,
                ..Default::default()
            },
            ..Default::default()
        };
        batch.n_commands =
            (controllers * (k as usize % TICKS_PER_LOG + 1)).min(r4_bus::LOG_COMMANDS) as u64;
        if k as usize % TICKS_PER_LOG == TICKS_PER_LOG - 1 {
            batch.n = TICKS_PER_LOG as u64;
            tick_log.send(&*batch).unwrap();
        }
        if k % 100 == 0 {
            status
                .send(&DriverStatus {
                    tick: k,
                    ..Default::default()
                })
                .unwrap();
            mon_ticks.drain(|_| {}).unwrap();
            mon_status.drain(|_| {}).unwrap();
        }
        // the logger lags by up to a second, as during a compression stall
        if k % 10_000 == 9_999 {
            log_ticks.drain(|_| {}).unwrap();
            log_ref.drain(|_| {}).unwrap();
            log_status.drain(|_| {}).unwrap();
        }
    }
    println!("{controllers} controllers, {ticks} ticks, logger and monitor on the tick log");
    print("/dev/shm files mapped by the stack:", &shm_usage());
    if mlock || onfault {
        const MCL_CURRENT: i32 = 1;
        const MCL_ONFAULT: i32 = 4;
        let (flags, label) = if onfault {
            (MCL_CURRENT | MCL_ONFAULT, "MCL_CURRENT | MCL_ONFAULT")
        } else {
            (MCL_CURRENT, "MCL_CURRENT")
        };
        // SAFETY: mlockall takes flags only.
        let r = unsafe { mlockall(flags) };
        println!("mlockall({label}) -> {r}");
        print("/dev/shm after mlockall:", &shm_usage());
    }
}

unsafe extern "C" {
    fn mlockall(flags: i32) -> i32;
}
