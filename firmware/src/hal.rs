//! The integration points with the camera board, through `embedded-hal` 1.0:
//! a result-ready strobe on an output pin (to measure latency with a logic
//! analyser: sensor line or frame strobe on one channel, this pin on the
//! other) and the sensor's register set-up over I2C.

use embedded_hal::digital::OutputPin;
use embedded_hal::i2c::I2c;

/// Most registers [`configure_sensor`] writes in one call (its loop bound).
pub const MAX_SENSOR_REGS: usize = 256;

/// A pin that pulses once per reported marker.
#[derive(Debug)]
pub struct ResultStrobe<P> {
    pin: P,
    pulses: u32,
}

impl<P: OutputPin> ResultStrobe<P> {
    /// Take `pin` and drive it low.
    ///
    /// # Errors
    /// The pin's error when it cannot be driven.
    pub fn new(mut pin: P) -> Result<Self, P::Error> {
        pin.set_low()?;
        Ok(ResultStrobe { pin, pulses: 0 })
    }

    /// One high-then-low pulse: a result is ready.
    ///
    /// # Errors
    /// The pin's error; the pulse count is not advanced.
    ///
    /// # Work bound
    /// Two pin writes.
    pub fn pulse(&mut self) -> Result<(), P::Error> {
        self.pin.set_high()?;
        self.pin.set_low()?;
        self.pulses = self.pulses.saturating_add(1);
        Ok(())
    }

    /// Pulses sent so far.
    pub const fn pulses(&self) -> u32 {
        self.pulses
    }

    /// Give the pin back.
    pub fn release(self) -> P {
        self.pin
    }
}

/// Write `(register, value)` pairs to the sensor at 7-bit address `addr`, in
/// order, one two-byte write each; at most [`MAX_SENSOR_REGS`] pairs (the
/// rest are ignored). Returns the number written.
///
/// # Errors
/// The bus error of the first write that fails; the pairs before it were
/// written.
///
/// # Work bound
/// `min(regs.len(), MAX_SENSOR_REGS)` bus writes.
pub fn configure_sensor<I: I2c>(
    i2c: &mut I,
    addr: u8,
    regs: &[(u8, u8)],
) -> Result<usize, I::Error> {
    let mut n = 0usize;
    for &(reg, val) in regs.iter().take(MAX_SENSOR_REGS) {
        i2c.write(addr, &[reg, val])?;
        n = n.saturating_add(1);
    }
    Ok(n)
}

#[cfg(test)]
mod tests {
    use super::*;
    extern crate std;
    use core::convert::Infallible;
    use embedded_hal::i2c::{ErrorKind, ErrorType, Operation};
    use std::vec::Vec;

    #[derive(Default)]
    struct Pin(Vec<bool>);
    impl embedded_hal::digital::ErrorType for Pin {
        type Error = Infallible;
    }
    impl OutputPin for Pin {
        fn set_low(&mut self) -> Result<(), Infallible> {
            self.0.push(false);
            Ok(())
        }
        fn set_high(&mut self) -> Result<(), Infallible> {
            self.0.push(true);
            Ok(())
        }
    }

    /// Records writes; fails the write numbered `fail_at`.
    struct Bus {
        writes: Vec<(u8, Vec<u8>)>,
        fail_at: Option<usize>,
    }
    impl ErrorType for Bus {
        type Error = ErrorKind;
    }
    impl I2c for Bus {
        fn transaction(&mut self, address: u8, ops: &mut [Operation<'_>]) -> Result<(), ErrorKind> {
            for op in ops {
                if let Operation::Write(b) = op {
                    if Some(self.writes.len()) == self.fail_at {
                        return Err(ErrorKind::Bus);
                    }
                    self.writes.push((address, b.to_vec()));
                }
            }
            Ok(())
        }
    }

    #[test]
    fn strobe_starts_low_and_pulses_high_then_low() {
        let mut s = ResultStrobe::new(Pin::default()).unwrap();
        s.pulse().unwrap();
        s.pulse().unwrap();
        assert_eq!(s.pulses(), 2);
        assert_eq!(s.release().0, [false, true, false, true, false]);
    }

    #[test]
    fn sensor_registers_are_written_in_order_and_errors_stop_the_list() {
        let mut bus = Bus {
            writes: Vec::new(),
            fail_at: None,
        };
        let regs = [(0x12, 0x80), (0x11, 0x01), (0x0c, 0x04)];
        assert_eq!(configure_sensor(&mut bus, 0x21, &regs), Ok(3));
        assert_eq!(
            bus.writes,
            [
                (0x21, std::vec![0x12, 0x80]),
                (0x21, std::vec![0x11, 0x01]),
                (0x21, std::vec![0x0c, 0x04])
            ]
        );
        let mut bad = Bus {
            writes: Vec::new(),
            fail_at: Some(1),
        };
        assert_eq!(configure_sensor(&mut bad, 0x21, &regs), Err(ErrorKind::Bus));
        assert_eq!(bad.writes.len(), 1);
        let long = [(0u8, 0u8); MAX_SENSOR_REGS + 5];
        let mut bus = Bus {
            writes: Vec::new(),
            fail_at: None,
        };
        assert_eq!(configure_sensor(&mut bus, 0x21, &long), Ok(MAX_SENSOR_REGS));
    }
}
