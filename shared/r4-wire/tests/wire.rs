//! VirtualWire on the real kernel: what it makes, and that dropping it removes all of it.
//! Root only; as another user it prints a skip line.

use std::process::Command;

use r4_wire::VirtualWire;

fn ip(args: &[&str]) -> (bool, String) {
    let out = Command::new("ip")
        .args(args)
        .output()
        .expect("ip (iproute2)");
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stdout).into_owned(),
    )
}

#[test]
fn a_wire_is_a_namespace_and_a_veth_pair_that_go_away_with_it() {
    // SAFETY: geteuid has no preconditions.
    if unsafe { libc::geteuid() } != 0 {
        println!("skip: needs root (network namespaces)");
        return;
    }
    let tag = VirtualWire::unique_tag();
    let w = VirtualWire::create(&tag).expect("create");
    assert_eq!(w.namespace(), format!("r4e-{tag}"));
    assert_eq!(w.master_interface(), format!("r4m-{tag}"));
    assert_eq!(w.sim_interface(), format!("r4s-{tag}"));
    // The master's end here and up; the emulator's end (and lo) up inside the namespace.
    let (ok, here) = ip(&["-o", "link", "show", w.master_interface()]);
    assert!(ok && here.contains(",UP,LOWER_UP>"), "{here}");
    let (ok, there) = ip(&["-n", w.namespace(), "-o", "link", "show"]);
    assert!(ok && there.contains(w.sim_interface()), "{there}");
    assert!(there.contains("lo: <LOOPBACK,UP"), "{there}");
    assert!(
        !ip(&["-o", "link", "show", w.sim_interface()]).0,
        "not in the root namespace"
    );
    // A program runs inside through the prefix.
    let prefix = w.exec_prefix();
    assert_eq!(prefix, ["ip", "netns", "exec", w.namespace()]);
    let out = w
        .command("ip")
        .args(["-o", "link", "show"])
        .output()
        .unwrap();
    assert!(String::from_utf8_lossy(&out.stdout).contains(w.sim_interface()));
    let (ns, m) = (w.namespace().to_string(), w.master_interface().to_string());
    drop(w);
    assert!(!ip(&["netns", "list"]).1.contains(&ns), "namespace removed");
    assert!(!ip(&["link", "show", &m]).0, "veth pair removed");
    // Tags that would not fit an interface name are refused before anything is made.
    assert!(VirtualWire::create("much-too-long").is_err());
}
