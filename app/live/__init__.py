"""The Live map's data side, without viser: the live sources and what one update shows.

Sources (each has `grid`, `pose`, `goal`, `colours`, `dt`, `step()` -> a pipeline result):
`app.live.sim_drive.SimDrive` (the simulated robot), `app.live.bag_replay.BagReplay` (a ROS
bag replayed, looping) and `app.live.robot.LiveRobot` (a robot over rosbridge), the last two
sharing `app.live.camera_source.CameraSource`. `app.live.run.LiveRun` steps one of them in a
thread; `app.live.view` turns a result into a `LiveView` of plain arrays. The viser page
(`app.ui.livemap`, `app.ui.live_scene`) maps browser events onto these and draws the views.
Submodules import lazily what they need, so `import app.live` stays light.
"""
