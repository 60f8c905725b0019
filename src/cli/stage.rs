//! The face-stage flags that decode, faces, face, retarget and eval-blink share.

use clap::Args;

use crate::face::iris::IrisPrecision;
use crate::face::pipeline::{Pick, StageOptions};
use crate::face::track::DetectMode;

/// Face-stage settings.
#[derive(Args, Debug, Clone)]
pub struct StageArgs {
    /// Which face a frame keeps when there are several: confident (highest score) or largest.
    #[arg(long, value_enum, default_value_t = Pick::Confident)]
    pub pick: Pick,
    /// Use the far-face detector (BlazeFace back model over tiles), for faces small in the frame.
    #[arg(long)]
    pub far: bool,
    /// Skip the iris model (over half of the stage's time); records are flagged NO_IRIS.
    #[arg(long)]
    pub no_iris: bool,
    /// How each frame's face is found: `track` detects every 10th frame and
    /// when tracking may be lost, following the landmarks in between;
    /// `every-frame` runs the detector on every frame (slower; see
    /// docs/pipeline.md for what it changes).
    #[arg(long, value_enum, default_value_t = DetectMode::Track)]
    pub detect: DetectMode,
    /// Which iris model: `float`, or `int8`, its quantisation (faster; see
    /// docs/pipeline.md for how far its points are from the float model's).
    #[arg(long, value_enum, default_value_t = IrisPrecision::Float)]
    pub iris: IrisPrecision,
}

impl StageArgs {
    /// The face stage these flags ask for.
    pub fn options(&self) -> StageOptions {
        StageOptions {
            pick: self.pick,
            far: self.far,
            iris: !self.no_iris,
            detect: self.detect,
            iris_precision: self.iris,
        }
    }
}
