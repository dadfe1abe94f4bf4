"""A ground vehicle for flights against a real PX4 (SITL or hardware): a pymavlink MAVLink system
(id 2, MAV_TYPE_GROUND_ROVER) that sends HEARTBEAT and GLOBAL_POSITION_INT at 2 Hz to the app's
port. It starts `--start-north-m` north of the given home, waits `--wait-s`, then drives north at
`--speed-mps` (straight on, or turning right on a circle of `--circle-radius-m`, which keeps a long
drive inside the app's geofence); its GPS stops after `--gps-for-s` (to check the app's hand-back)
and the script ends after `--duration-s`.

    python tests/interop/ground_vehicle.py --to udpout:127.0.0.1:14540 --duration-s 75 --gps-for-s 55

Defaults: PX4 SIH's home (47.397742 N, 8.545594 E, 489.4 m), a 0.4 m deck.
"""
import argparse
import math
import time

from pymavlink import mavutil


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--to", default="udpout:127.0.0.1:14540", help="pymavlink connection string")
    ap.add_argument("--sysid", type=int, default=2)
    ap.add_argument("--home", type=float, nargs=3, default=[47.397742, 8.545594, 489.4],
                    metavar=("LAT", "LON", "ALT"))
    ap.add_argument("--start-north-m", type=float, default=4.0)
    ap.add_argument("--deck-height-m", type=float, default=0.4)
    ap.add_argument("--wait-s", type=float, default=10.0)
    ap.add_argument("--speed-mps", type=float, default=1.0)
    ap.add_argument("--circle-radius-m", type=float, default=0.0,
                    help="turn right on a circle of this radius (0: straight north)")
    ap.add_argument("--gps-for-s", type=float, default=1e9)
    ap.add_argument("--duration-s", type=float, default=60.0)
    a = ap.parse_args()
    m = mavutil.mavlink_connection(a.to, source_system=a.sysid, source_component=1)
    lat0, lon0, alt0 = a.home
    t0 = time.monotonic()
    while (t := time.monotonic() - t0) < a.duration_s:
        moving = t > a.wait_s
        d_m = a.speed_mps * max(0.0, t - a.wait_s)
        if a.circle_radius_m > 0.0:
            # Heading psi = d / R from north; centre R east of the start.
            r = a.circle_radius_m
            psi = d_m / r
            north_m = a.start_north_m + r * math.sin(psi)
            east_m = r * (1.0 - math.cos(psi))
        else:
            psi, north_m, east_m = 0.0, a.start_north_m + d_m, 0.0
        lat = lat0 + math.degrees(north_m / 6_371_000.0)
        lon = lon0 + math.degrees(east_m / (6_371_000.0 * math.cos(math.radians(lat0))))
        v = a.speed_mps if moving else 0.0
        m.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_GROUND_ROVER,
                             mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0,
                             mavutil.mavlink.MAV_STATE_ACTIVE)
        if t < a.gps_for_s:
            m.mav.global_position_int_send(
                int(t * 1000), int(lat * 1e7), int(lon * 1e7),
                int((alt0 + a.deck_height_m) * 1000), int(a.deck_height_m * 1000),
                int(100 * v * math.cos(psi)), int(100 * v * math.sin(psi)), 0,
                int(math.degrees(psi) % 360.0 * 100))
        time.sleep(0.5)


if __name__ == "__main__":
    main()
