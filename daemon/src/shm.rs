//! The loop's ports over iceoryx2 shared memory (the `daemon` feature): what `isochrond` wires.

use std::time::Duration;

use ipc_types::ports::{IpcError, Publisher, Receiver, Sender};
use ipc_types::{PdTarget, RobotState, TickRecord};

use super::{StateInput, TargetOutput, TickRecords};

impl StateInput for Receiver<RobotState> {
    type Error = IpcError;

    fn latest(&mut self) -> Result<Option<RobotState>, IpcError> {
        Receiver::latest(self)
    }

    fn wait_latest(&mut self, timeout: Duration) -> Result<Option<RobotState>, IpcError> {
        Receiver::wait_latest(self, timeout)
    }
}

impl TargetOutput for Sender<PdTarget> {
    type Error = IpcError;

    fn send(&mut self, target: PdTarget) -> Result<(), IpcError> {
        Sender::send(self, target)
    }
}

impl TickRecords for Publisher<TickRecord> {
    type Error = IpcError;

    fn send(&mut self, record: &TickRecord) -> Result<(), IpcError> {
        Publisher::send(self, *record)
    }
}
