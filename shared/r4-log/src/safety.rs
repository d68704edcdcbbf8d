//! Safety stops and resets as the log's events, told by the driver's statuses.
//!
//! The supervisor's latched state and its newest stop's cause travel in every `DriverStatus`
//! (every 100 ticks, and after each control request the driver carries out), so a reader of the
//! statuses learns each stop (its count goes up) and each reset (stopped, then ok) at most one
//! status period late. A logger that attaches while a stop is latched records that stop, at the
//! tick it was found: the first status says all of it. A stop cleared before the logger
//! attached is not recorded, since when it was cleared is not known; nor is a reset whose
//! status was lost in between (its tick is unknown too).

use r4_bus::{DriverStatus, SafetyEvent, safety_event, safety_state};

/// The safety supervisor as the statuses of a driver run have told it so far.
#[derive(Clone, Copy, Debug, Default)]
pub struct SafetyWatch {
    /// (driver epoch, stops counted, stopped) of the newest status.
    last: Option<(u64, u64, bool)>,
}

impl SafetyWatch {
    /// The event status `s` tells (of a stack whose period is `dt`, s), if any: a stop the
    /// statuses before it had not counted, or the reset of a latched stop.
    pub fn see(&mut self, s: &DriverStatus, dt: f64) -> Option<SafetyEvent> {
        let stopped = s.safety_state != safety_state::OK;
        let (stops, was_stopped) = match self.last {
            Some((epoch, stops, was)) if epoch == s.driver_epoch => (stops, was),
            // The first status of a driver run: a latched stop is news, whenever it was found.
            _ => (
                s.safety_stops - u64::from(stopped && s.safety_stops > 0),
                false,
            ),
        };
        self.last = Some((s.driver_epoch, s.safety_stops, stopped));
        if s.safety_stops > stops && stopped {
            Some(SafetyEvent::of(safety_event::STOP, s.safety_tick, dt, s))
        } else if was_stopped && !stopped {
            Some(SafetyEvent::of(safety_event::RESET, s.tick, dt, s))
        } else {
            None
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use r4_bus::safety_kind;

    fn status(epoch: u64, tick: u64, state: u64, stops: u64, stop_tick: u64) -> DriverStatus {
        DriverStatus {
            tick,
            driver_epoch: epoch,
            safety_state: state,
            safety_stops: stops,
            safety_tick: stop_tick,
            safety_kind: if stops > 0 {
                safety_kind::JOINT_SPEED
            } else {
                safety_kind::NONE
            },
            safety_joint: 0,
            safety_value: 14.5,
            safety_limit: 14.0,
            safety_category: 2,
            ..Default::default()
        }
    }

    /// (event, tick) of each event the statuses tell.
    fn told(statuses: &[DriverStatus]) -> Vec<(u64, u64)> {
        let mut w = SafetyWatch::default();
        statuses
            .iter()
            .filter_map(|s| w.see(s, 1e-4))
            .map(|e| (e.event, e.tick))
            .collect()
    }

    #[test]
    fn a_stop_is_told_at_the_tick_it_was_found_and_its_reset_at_the_status_after_it() {
        use safety_state::{OK, STOPPED, STOPPING};
        let run = [
            status(7, 100, OK, 0, 0),
            status(7, 200, STOPPING, 1, 142),
            status(7, 300, STOPPED, 1, 142),
            status(7, 351, OK, 1, 142),
            status(7, 400, OK, 1, 142),
            status(7, 500, STOPPED, 2, 433),
        ];
        assert_eq!(
            told(&run),
            vec![
                (safety_event::STOP, 142),
                (safety_event::RESET, 351),
                (safety_event::STOP, 433)
            ]
        );
        let mut w = SafetyWatch::default();
        let e = w.see(&run[1], 1e-4).expect("a stop");
        assert_eq!(
            (e.kind, e.joint, e.category, e.stops),
            (safety_kind::JOINT_SPEED, 1, 2, 1)
        );
        assert_eq!(e.kind_name.as_str(), "joint_speed");
        assert_eq!(
            e.text(),
            "joint 1 at 14.50 rad/s, beyond its limit ±14.00 rad/s"
        );
        assert!((e.t - 0.0142).abs() < 1e-12);
    }

    #[test]
    fn a_logger_attaching_during_a_latched_stop_records_it_and_not_a_cleared_one() {
        use safety_state::{OK, STOPPED};
        assert_eq!(
            told(&[
                status(7, 9000, STOPPED, 3, 4321),
                status(7, 9100, OK, 3, 4321)
            ]),
            vec![(safety_event::STOP, 4321), (safety_event::RESET, 9100)]
        );
        assert!(told(&[status(7, 9000, OK, 3, 4321)]).is_empty());
        // A restarted driver counts from zero: its stop is news.
        assert_eq!(
            told(&[
                status(7, 900, STOPPED, 2, 50),
                status(8, 300, STOPPED, 1, 250)
            ]),
            vec![(safety_event::STOP, 50), (safety_event::STOP, 250)]
        );
    }
}
