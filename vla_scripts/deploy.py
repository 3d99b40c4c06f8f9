"""Serve an OpenVLA checkpoint over HTTP: ``POST /act`` (SPEC §6), ``GET /health``, ``GET /metadata``.

    python vla_scripts/deploy.py --openvla_path DIR [--host 127.0.0.1] [--port 8000] [--api_key K]
                                 [--load_in_8bit | --load_in_4bit] [--center_crop]

``DIR`` is a checkpoint in the released layout (SPEC §4). The server binds loopback unless ``--host`` says
otherwise; on any other address, set an API key (``--api_key`` or the ``OPENVLA_API_KEY`` environment variable, which
keeps it out of the process list). ``--center_crop`` is for models trained with image augmentation. Boolean flags may
be given bare (``--load_in_8bit``) or with a value (``--load_in_8bit true``). All flags: ``--help``, or
:class:`prismatic.serving.deploy.DeployConfig`.

A robot-side client: ``prismatic.serving.PolicyClient("http://127.0.0.1:8000").act(image, "pick up the cup")``.
"""

from prismatic.serving.deploy import main

if __name__ == "__main__":
    main()
