"""The ctypes mirrors against the Rust layouts (every size, alignment and field offset), the
client's codes against the wire enums, and its topic table against the service registry.

They come from ``isochronctl layouts``, ``isochronctl enums`` and ``isochronctl services`` (as
JSON), in the files named by ``$ISOCHRON_LAYOUTS``, ``$ISOCHRON_ENUMS`` and
``$ISOCHRON_SERVICES`` or by running ``$ISOCHRONCTL``.
"""

import ctypes
import json
import os
import subprocess
import unittest

from isochron import messages


def rust_json(env: str, subcommand: str):
    """What ``isochronctl SUBCOMMAND`` prints, from the file named by ``$ENV`` or by running
    ``$ISOCHRONCTL``."""
    path = os.environ.get(env)
    if path:
        with open(path) as f:
            return json.load(f)
    ctl = os.environ.get("ISOCHRONCTL")
    if not ctl:
        raise unittest.SkipTest(f"set ${env} or $ISOCHRONCTL to check against isochronctl {subcommand}")
    return json.loads(subprocess.run([ctl, subcommand], check=True, capture_output=True, text=True).stdout)


def rust_layouts():
    return rust_json("ISOCHRON_LAYOUTS", "layouts")


def rust_services():
    return rust_json("ISOCHRON_SERVICES", "services")


def rust_enums():
    return rust_json("ISOCHRON_ENUMS", "enums")


def snake(name: str) -> str:
    """``SlowMotion`` → ``slow_motion``."""
    return "".join("_" + c.lower() if c.isupper() and i else c.lower() for i, c in enumerate(name))


class Layouts(unittest.TestCase):
    def test_every_rust_message_has_a_mirror_with_its_layout(self):
        layouts = rust_layouts()
        self.assertEqual(len(layouts), len(messages.ALL))
        for layout in layouts:
            name = layout["type_name"]
            with self.subTest(name):
                mirror = messages.ALL.get(name)
                self.assertIsNotNone(mirror, f"no mirror of {name}")
                self.assertEqual(ctypes.sizeof(mirror), layout["size"], f"{name} size")
                self.assertEqual(ctypes.alignment(mirror), layout["align"], f"{name} alignment")
                mirrored = [f for f, _ in mirror._fields_]
                self.assertEqual(mirrored, [f for f, _ in layout["fields"]], f"{name} fields")
                for field, offset in layout["fields"]:
                    self.assertEqual(getattr(mirror, field).offset, offset, f"{name}.{field} offset")



class Enums(unittest.TestCase):
    def test_the_command_kinds_and_lifecycle_states_are_the_rust_discriminants(self):
        enums = rust_enums()
        control = {snake(name): value for name, value in enums["ControlKind"]}
        self.assertEqual(messages.CONTROL_KINDS, control)
        lifecycle = {value: snake(name) for name, value in enums["Lifecycle"]}
        self.assertEqual(messages.LIFECYCLE, lifecycle)


class Services(unittest.TestCase):
    def test_every_topic_opens_as_the_registry_says(self):
        from isochron import client

        specs = {s["name"]: s for s in rust_services()}
        opened = {service for service, *_ in client._TOPICS.values()}
        self.assertEqual(opened | {"control"}, set(specs), "a topic of the registry without a mirror, or the reverse")
        for topic, (service, kind, history, buffer, publishers) in client._TOPICS.items():
            with self.subTest(topic):
                s = specs[service]
                self.assertEqual(kind.type_name(), s["type_name"])
                self.assertEqual((history, buffer, publishers), (s["history"], s["subscriber_buffer"], s["max_publishers"]))
        control = specs["control"]
        self.assertEqual(
            (control["type_name"], control["response_type"], control["max_subscribers"], control["max_publishers"]),
            (messages.ControlCommand.type_name(), messages.CommandReply.type_name(), client.CONTROL_CLIENTS, client.CONTROL_SERVERS),
        )


if __name__ == "__main__":
    unittest.main()
