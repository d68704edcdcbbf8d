//! The driver loop's control requests honour their deadlines (issue 27, defect 1): a request
//! taken after its client gave up is answered "expired" and changes nothing.

mod common;
use common::*;
use r4_bus::control::{Request, refusal};
use r4_bus::{Command, Name};
use r4_plant::SimPlant;
use r4_stack::driver::DriverCore;
use r4_stack::sim::driver_options;

fn cmd(name: &str, tick: u64) -> Command {
    Command {
        tick,
        torque: [0.2; 4],
        controller: Name::new(name).unwrap(),
        ..Default::default()
    }
}

/// A driver with `a` active and `b` a healthy standby that agrees with it.
fn driver_with_standby() -> DriverCore<SimPlant> {
    let robot = robot();
    let sc = scenario("paper-20g-200g", &robot);
    let plant = SimPlant::new(sc.plant_params(&robot)).unwrap();
    let o = driver_options(&robot, &sc, r4_bus::driver_mode::REALTIME, 7);
    let mut d = DriverCore::new(plant, o, vec![]);
    assert!(d.activate_at_start(Name::new("a").unwrap()));
    assert!(d.register(Name::new("b").unwrap()));
    for k in 0..200 {
        d.begin_tick();
        d.offer(&cmd("a", k));
        d.offer(&cmd("b", k));
        d.finish_tick().unwrap();
    }
    d
}

fn swap_to_b() -> Request {
    Request::Swap {
        name: Name::new("b").unwrap(),
        blend_ticks: Request::DEFAULT_BLEND,
        force: false,
    }
}

#[test]
fn a_swap_taken_after_its_deadline_is_expired_and_not_carried_out() {
    let mut d = driver_with_standby();
    let st = d.status();
    let r = d.answer(swap_to_b(), 1_000, 1_001, &st);
    assert!(!r.is_ok());
    assert_eq!(r.refusal, refusal::EXPIRED, "{}", r.message());
    assert!(r.message().starts_with("expired"), "{}", r.message());
    for k in 200..300 {
        d.begin_tick();
        d.offer(&cmd("a", k));
        d.offer(&cmd("b", k));
        d.finish_tick().unwrap();
    }
    assert_eq!(
        d.active_name().as_str(),
        "a",
        "the expired swap was carried out"
    );
    assert!(d.status().last_swap_to.is_none());
}

#[test]
fn a_request_within_its_deadline_is_carried_out() {
    let mut d = driver_with_standby();
    let st = d.status();
    let r = d.answer(swap_to_b(), 1_000, 1_000, &st);
    assert!(r.is_ok(), "{}", r.message());
    assert!(r.switch_tick > 0);
}

#[test]
fn an_expired_hold_or_payload_change_does_nothing() {
    let mut d = driver_with_standby();
    let st = d.status();
    let r = d.answer(Request::Hold, 5, 6, &st);
    assert_eq!(r.refusal, refusal::EXPIRED);
    assert!(!d.is_holding());
    let r = d.answer(Request::SetPayload { kg: 0.4 }, 5, 6, &st);
    assert_eq!(r.refusal, refusal::EXPIRED);
    // a status is harmless, but an expired one is refused too: nobody waits for it
    assert_eq!(
        d.answer(Request::Status, 5, 6, &st).refusal,
        refusal::EXPIRED
    );
}
