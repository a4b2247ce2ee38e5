// Wire formats of the hybridscr robot.
//
// Two protocols share one UDP socket:
//  * SCR, the text protocol of the Simulated Car Racing championship (gym_torcs, snakeoil and
//    the SCR C++/Java clients speak it): "SCR(init a1 .. a19)" -> "***identified***", then one
//    sensor string per tick answered by one action string.
//  * A binary lock-step protocol used by hybrid_torchrl's TorcsEnv: one ObsPacket per tick,
//    answered by one ActPacket. Little-endian, fixed size, no parsing.
//
// The order of Observation::values is mirrored by OBSERVATION_FIELDS in
// hybrid_torchrl/envs/torcs/protocol.py; kProtocolVersion changes whenever it changes.
#ifndef HYBRIDSCR_PROTOCOL_H
#define HYBRIDSCR_PROTOCOL_H

#include <stdint.h>

#include <string>

#include "sensors.h"

namespace scr {

const uint32_t kProtocolVersion = 1;
const uint32_t kObsMagic = 0x314f5448;  // "HTO1" little-endian
const uint32_t kActMagic = 0x31415448;  // "HTA1" little-endian

// Indices into Observation::values.
enum Field {
    F_ANGLE = 0,
    F_CUR_LAP_TIME,
    F_DAMAGE,
    F_DIST_FROM_START,
    F_DIST_RACED,
    F_FOCUS,  // 5 values
    F_FUEL = F_FOCUS + kFocusSensors,
    F_GEAR,
    F_LAST_LAP_TIME,
    F_OPPONENTS,  // 36 values
    F_RACE_POS = F_OPPONENTS + kOpponentSensors,
    F_RPM,
    F_SPEED_X,
    F_SPEED_Y,
    F_SPEED_Z,
    F_TRACK,  // 19 values
    F_TRACK_POS = F_TRACK + kTrackSensors,
    F_WHEEL_SPIN_VEL,  // 4 values
    F_Z = F_WHEEL_SPIN_VEL + 4,
    // Beyond SCR: what an evaluation needs without a second channel.
    F_TIME,          // simulated seconds since the episode started
    F_LAPS,          // laps completed in this episode
    F_POS_X,         // world position [m]
    F_POS_Y,
    F_YAW,           // world heading [rad]
    F_TRACK_LENGTH,  // [m]
    F_SEG_WIDTH,     // width of the track at the car [m]
    F_CAR_STATE,     // TORCS car state bits (RM_CAR_STATE_*)
    F_STEER_APPLIED,
    F_ACCEL_APPLIED,
    F_BRAKE_APPLIED,
    F_COUNT
};

// Observation flags.
const uint32_t kFlagFirst = 1u << 0;     // first tick of an episode
const uint32_t kFlagCarOut = 1u << 1;    // car eliminated, broken or out of fuel: episode over
const uint32_t kFlagRaceOver = 1u << 2;  // the race ended on its own (laps done)

// Action commands.
const uint32_t kCmdDrive = 0;
const uint32_t kCmdRestart = 1;  // end this episode, start a new race in the same process
const uint32_t kCmdQuit = 2;     // leave TORCS
const uint32_t kCmdResend = 3;   // the client missed the last observation: send it again

const int32_t kGearAuto = 100;  // the robot shifts by itself

struct Observation {
    double values[F_COUNT];
};

#pragma pack(push, 1)
struct ObsPacket {
    uint32_t magic;
    uint32_t version;
    uint32_t episode;
    uint32_t tick;
    uint32_t flags;
    uint32_t pad;
    double values[F_COUNT];
};

struct ActPacket {
    uint32_t magic;
    uint32_t episode;
    uint32_t tick;  // the observation tick this answers
    uint32_t cmd;
    double steer;   // [-1, 1], positive = left
    double accel;   // [0, 1]
    double brake;   // [0, 1]
    double clutch;  // [0, 1]
    double focus;   // degrees, for the focus rangefinders
    int32_t gear;   // -1..6, or kGearAuto
    int32_t meta;   // unused, zero
};
#pragma pack(pop)

// What a client asks for in one tick.
struct Action {
    double steer = 0.0;
    double accel = 0.0;
    double brake = 0.0;
    double clutch = 0.0;
    double focus = 360.0;  // out of range: focus sensors read -1
    int gear = 1;
    int meta = 0;
};

// SCR sensor string, fields in the order of the SCR server.
std::string format_scr(const Observation &obs);

// Parses "(accel a)(brake b)(gear g)(steer s)(clutch c)(focus f)(meta m)"; missing fields keep
// their value in *action. Returns false if no field was recognised.
bool parse_scr_action(const char *text, Action *action);

// Parses "ID(init a1 a2 ...)"; fills up to kTrackSensors angles in degrees. Returns the number
// of angles read, or -1 if the text is not an init message.
int parse_scr_init(const char *text, double *angles_deg);

}  // namespace scr

#endif
