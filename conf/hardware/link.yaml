# The robot link (hardware/README.md): shared by the planner (`execute` stage) and the
# robot server (`python -m hardware.robot`). Paths are files you create; no secret goes
# into this config (it enters cache keys and provenance).
prefix: funcgrasp/robot       # key space: every key is <prefix>/<topic> (a ROS 2 namespace, no leading slash)
endpoint: tcp/127.0.0.1:7447  # the server's router listens here, the planner connects here
allow_network: false          # true: the endpoint may be off loopback (then use tls/, see hardware/README.md)
credentials: null             # robot side: user:password dictionary file of the router (required by the server)
planner_user: planner         # the only identity that may command the robot and clear the e-stop
planner_secret: null          # planner side: file with the planner's one "user:password" line
monitor_users: []             # identities that may watch the state topics and press the e-stop
connect_timeout: 3.0          # s to connect and to get the server's answers
