//! Why a reading is refused: the engine's input faults, with stable codes for compact logs
//! and the C interface.

/// Why a reading was refused. The engine's state is unchanged by a refused reading, except
/// after a [`InputError::Gap`], where it has restarted.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
#[non_exhaustive]
pub enum InputError {
    /// The sample has another number of channels than the model.
    WrongChannelCount {
        /// Channels the model reads.
        expected: usize,
        /// Channels given.
        found: usize,
    },
    /// A channel is NaN or infinite.
    NotFinite {
        /// Which channel.
        channel: usize,
    },
    /// A channel is outside the range the model was calibrated for.
    OutOfRange {
        /// Which channel.
        channel: usize,
    },
    /// The time did not advance.
    TimeNotIncreasing {
        /// Time of the previous sample, ms.
        last_ms: u64,
        /// Time given, ms.
        found_ms: u64,
    },
    /// More than the blob's `gap_ms` (1.5 sampling intervals from `calib export`) since the
    /// previous sample. The engine has restarted
    /// (warm-up again); the sample was not used: push it again to begin the new segment.
    Gap {
        /// Time of the previous sample, ms.
        last_ms: u64,
        /// Time given, ms.
        found_ms: u64,
    },
    /// No blob is loaded (an [`crate::Engine::EMPTY`] that was never reloaded): nothing to run.
    NoModel,
    /// The clock went backwards (a reset clock, or an earlier reading after a wrong future
    /// one). The engine has restarted (warm-up again) so that stale context is never used; the
    /// sample was not used: push it again to begin the new segment.
    ClockBackwards {
        /// Time of the previous sample, ms.
        last_ms: u64,
        /// Time given, ms.
        found_ms: u64,
    },
}

impl InputError {
    /// The fault as a number (0 wrong channel count, 1 not finite, 2 out of range, 3 time not
    /// increasing, 4 gap, 5 no model, 6 clock backwards), for compact logs such as the
    /// firmware's output lines.
    pub const fn code(self) -> u8 {
        match self {
            InputError::WrongChannelCount { .. } => 0,
            InputError::NotFinite { .. } => 1,
            InputError::OutOfRange { .. } => 2,
            InputError::TimeNotIncreasing { .. } => 3,
            InputError::Gap { .. } => 4,
            InputError::NoModel => 5,
            InputError::ClockBackwards { .. } => 6,
        }
    }
}

impl core::fmt::Display for InputError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match *self {
            InputError::WrongChannelCount { expected, found } => {
                write!(f, "{found} channels where the model reads {expected}")
            }
            InputError::NotFinite { channel } => write!(f, "channel {channel} is not finite"),
            InputError::OutOfRange { channel } => write!(
                f,
                "channel {channel} is outside the range the model was calibrated for"
            ),
            InputError::TimeNotIncreasing { last_ms, found_ms } => write!(
                f,
                "time {found_ms} ms does not come after the previous sample's {last_ms} ms"
            ),
            InputError::Gap { last_ms, found_ms } => write!(
                f,
                "gap from {last_ms} ms to {found_ms} ms: the engine restarted (push the reading again)"
            ),
            InputError::NoModel => write!(f, "no blob is loaded: reload the engine with one"),
            InputError::ClockBackwards { last_ms, found_ms } => write!(
                f,
                "time {found_ms} ms is before the previous sample's {last_ms} ms: the engine restarted (push the reading again)"
            ),
        }
    }
}

impl core::error::Error for InputError {}
