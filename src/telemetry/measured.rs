//! What of a grid sample's state was measured, component by component.

/// Which components of a grid sample's state were measured at its instant. A component
/// is measured when a message carrying it lies within half a grid period of the grid
/// point, and the estimator did estimate it (an EKF without GPS holds its horizontal
/// position still). Between samples of a slower stream (a log's 10 Hz position on the
/// 20 Hz grid) the value is interpolated, and a loss or a score that counted it would be
/// judging the interpolation, not the vehicle.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub struct Measured(u16);

impl Measured {
    pub const ALL: Self = Self(0x0fff);
    /// The state's parts, as component ranges.
    pub const POSITION: std::ops::Range<usize> = 0..3;
    pub const HORIZONTAL: std::ops::Range<usize> = 0..2;
    pub const VELOCITY: std::ops::Range<usize> = 3..6;
    pub const ATTITUDE: std::ops::Range<usize> = 6..9;
    pub const RATES: std::ops::Range<usize> = 9..12;

    /// Whether state component `i` (0..12) was measured.
    pub fn component(&self, i: usize) -> bool {
        self.0 >> i & 1 == 1
    }

    /// Whether every one of `components` was.
    pub fn all_of(&self, mut components: std::ops::Range<usize>) -> bool {
        components.all(|i| self.component(i))
    }

    /// Marks `components` measured or not.
    pub fn set(&mut self, components: std::ops::Range<usize>, measured: bool) {
        for i in components {
            self.0 = self.0 & !(1 << i) | u16::from(measured) << i;
        }
    }

    /// The components not measured as bits (component `i` is bit `i`): 0 when all were.
    pub fn missing_bits(&self) -> u16 {
        !self.0 & Self::ALL.0
    }

    /// The inverse of [`Measured::missing_bits`] (higher bits ignored).
    pub fn from_missing_bits(bits: u16) -> Self {
        Self(!bits & Self::ALL.0)
    }
}
