//! The engine's async calls: [`Engine::infer_async`] and [`Engine::infer_into_async`], and
//! the future that polls an inference in flight without blocking its executor.

use std::future::Future;
use std::pin::Pin;
use std::task::{Context, Poll};

use crate::engine::{Engine, Prediction, RobotState};
use crate::error::Result;
use crate::frame::Frame;
use crate::pipeline::InferOptions;
use crate::submission::Pending;

impl Engine {
    /// [`Engine::infer`] as a future that never blocks its executor (tokio, a browser's
    /// event loop): woken by the device or the thread pool when the result is ready.
    ///
    /// ```
    /// # use embodied_diffusion::*;
    /// # fn main() -> Result<()> {
    /// # let options = EngineOptions { backend: BackendChoice::Cpu, ..Default::default() };
    /// # let mut engine = Engine::random(Preset::Tiny, 0, &options)?;
    /// # let rgb = vec![90u8; 64 * 48 * 3];
    /// # let state = RobotState { pose: [0.0, 0.0, 0.3, 0.0, 0.0, 0.0], embodiment: "ugv" };
    /// # let o = InferOptions { candidates: 1, steps: 2, ..Default::default() };
    /// // In an async task (tokio::spawn, wasm_bindgen_futures::spawn_local, ...):
    /// let plan = pollster::block_on(async {
    ///     engine.infer_async(&Frame::rgb8(64, 48, &rgb), &state, &o).await
    /// })?;
    /// # assert_eq!(plan.heatmaps.len(), 1);
    /// # Ok(())
    /// # }
    /// ```
    pub async fn infer_async(
        &mut self,
        frame: &Frame<'_>,
        state: &RobotState<'_>,
        options: &InferOptions,
    ) -> Result<Prediction> {
        let mut p = Prediction::default();
        self.infer_into_async(frame, state, options, &mut p).await?;
        Ok(p)
    }

    /// [`Engine::infer_into`] as a future (see [`Engine::infer_async`]). Dropped before it
    /// completes, the inference is discarded by the engine's next submission.
    pub async fn infer_into_async(
        &mut self,
        frame: &Frame<'_>,
        state: &RobotState<'_>,
        options: &InferOptions,
        out: &mut Prediction,
    ) -> Result<()> {
        let pending = self.submit(frame, state, options)?;
        Collecting {
            engine: self,
            pending: Some(pending),
            out,
        }
        .await
    }
}

/// The future of [`Engine::infer_into_async`] once submitted: polls the engine without
/// blocking and is woken by the device (GPU) or the pool (native). Dropped before it
/// completes, it leaves the inference to be discarded by the engine's next submit.
pub(crate) struct Collecting<'a> {
    pub(crate) engine: &'a mut Engine,
    pub(crate) pending: Option<Pending>,
    pub(crate) out: &'a mut Prediction,
}

impl Future for Collecting<'_> {
    type Output = Result<()>;

    fn poll(self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<Self::Output> {
        let this = self.get_mut();
        let Some(pending) = &this.pending else {
            return Poll::Ready(Ok(()));
        };
        match this
            .engine
            .poll_collect(pending, this.out, Some(cx.waker()))
        {
            Ok(false) => Poll::Pending,
            done => {
                this.pending = None;
                Poll::Ready(done.map(|_| ()))
            }
        }
    }
}

impl Drop for Collecting<'_> {
    fn drop(&mut self) {
        if self.pending.is_some() {
            self.engine.abandon_in_flight();
        }
    }
}
