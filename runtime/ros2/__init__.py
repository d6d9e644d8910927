"""ROS 2 robots as the world of distributed execution: topics and keys over Zenoh, the tracker's world link, a simulated ROS 2 robot team."""
