# One tick of isochrond's fixed-rate loop (ipc_types::TickRecord).
std_msgs/Header header
uint64 seq            # the tick's number, from 1
uint64 state_seq      # the robot state it used
uint64 target_seq     # the target it sent
uint32 faults         # ipc_types::fault bits
uint32 flags          # ipc_types::tick_flags bits
float64 speed         # phase-speed factor in force
float64 scale         # motion scale in force
float64 gain          # full feedback gain, 1/s (0: no feedback)
float64[] phase       # the latent's phases after the feedback, rad, unwrapped
float64[] amplitude   # the latent's amplitudes after the feedback
float64[] correction  # the feedback's correction of the whole latent (phases first)
float64[] desired     # the desired observation, robot units (the model card names them)
float64[] measured    # the measured observation
