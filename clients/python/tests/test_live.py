"""Against a running simulator and isochrond (``$ISOCHRON_NAMESPACE``; set
``$ISOCHRON_LIVE=1``): subscriptions, commands with their replies and refusals, versions."""

import os
import unittest

import isochron
from isochron import messages as m


@unittest.skipUnless(os.environ.get("ISOCHRON_LIVE") == "1", "needs ur5e-sim and isochrond running ($ISOCHRON_LIVE=1)")
class Live(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        cls.client = isochron.Client()

    def test_status_names_the_policy_and_the_rate(self):
        t = self.client.status()
        self.assertEqual(t.version, m.VERSION)
        self.assertEqual(t.policy, 1, "phase_amplitude")
        self.assertAlmostEqual(t.rate_hz, 50.0)

    def test_states_and_ticks_arrive_in_order_with_the_latent(self):
        states = self.client.states().take(50, timeout=5)
        self.assertEqual(len(states), 50)
        seqs = [s.seq for s in states]
        self.assertEqual(seqs, list(range(seqs[0], seqs[0] + 50)), "every state, in order")
        ticks = self.client.ticks().take(10, timeout=5)
        self.assertEqual(len(ticks), 10)
        self.assertEqual([t.seq for t in ticks], list(range(ticks[0].seq, ticks[0].seq + 10)))
        t = ticks[-1].to_dict()
        self.assertEqual(t["phases"], 1)
        self.assertEqual(len(t["latent"]), ticks[-1].latent_dim)
        self.assertGreater(ticks[-1].latent_dim, 1)
        self.assertEqual(len(t["measured"]), 6)

    def test_a_command_is_applied_and_a_refusal_raises_with_the_reason(self):
        with self.assertRaises(isochron.CommandRefused) as refused:
            self.client.command("slow_motion", 5.0)
        self.assertIn("speed", refused.exception.message)
        reply = self.client.command("slow_motion", 0.5)
        self.assertEqual(reply.accepted, 1)
        ticks = self.client.ticks().take(5, timeout=5)
        self.assertTrue(ticks and all(t.speed == 0.5 for t in ticks), [t.speed for t in ticks])
        self.client.command("slow_motion", 1.0)
        log = self.client.subscribe("control_log")
        self.client.command("status")
        record = log.take(1, timeout=2)
        self.assertEqual(len(record), 1)
        self.assertEqual(record[0].command.kind, m.CONTROL_KINDS["status"])
        with self.assertRaises(ValueError):
            self.client.command("jump")

    def test_the_controller_comes_up_holding_and_starts_and_holds_on_command(self):
        import time

        def wait_for(state):
            end = time.monotonic() + 3.0
            while time.monotonic() < end:
                t = self.client.status()
                if m.LIFECYCLE.get(t.lifecycle) == state:
                    return t
                time.sleep(0.05)
            self.fail(f"not {state} after 3 s")

        t = wait_for("holding")
        self.assertGreaterEqual(t.start_distance_rad, 0.0, "holding with a robot state")
        self.assertEqual(self.client.command("start").accepted, 1)
        self.assertEqual(wait_for("running").start_distance_rad, -1.0)
        with self.assertRaises(isochron.CommandRefused) as again:
            self.client.command("start")
        self.assertIn("already running", again.exception.message)
        self.assertEqual(self.client.command("hold").accepted, 1)
        wait_for("holding")

    def test_a_missing_daemon_and_another_version_are_errors(self):
        other = isochron.Client(namespace=self.client.namespace + "-nobody")
        with self.assertRaises(isochron.DaemonNotRunning):
            other.command("status", timeout=0.2)
        with self.assertRaises(isochron.VersionMismatch):
            isochron.check_version(m.RobotState(version=m.VERSION + 1))


if __name__ == "__main__":
    unittest.main()
