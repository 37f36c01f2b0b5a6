"""Who is who on the link: MAVLink system and component ids of the two processors."""

#: The drone: both processors belong to one MAVLink system.
SYSTEM_ID = 1
#: The STM32 flight controller (MAV_COMP_ID_AUTOPILOT1).
STM32_COMPONENT = 1
#: The AI-deck's GAP8 (MAV_COMP_ID_ONBOARD_COMPUTER).
GAP8_COMPONENT = 191
