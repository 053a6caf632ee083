// A tracker server like the library's Tracker/TrackerServer example, but testable: it binds
// an ephemeral port (argument 0) and prints "PORT <port>", then for each of <cycles>
// connections sends <n> TRANSFORM messages cycling over the given device names (PLUS naming,
// e.g. Sensor0ToTracker), printing each one as
//   SENT <device> m00 m01 m02 m03 m10 ... m23
// and closes the connection (the tracker "goes away"); after the last cycle it exits.
// Matrices: rotation from the quaternion (cos(a/2), sin(a/2) * unit axis) with a = 0.3 k,
// translation (50 cos(0.2 k), 50 sin(0.2 k), 10 + k), k = message index.
// Usage: igtl_tracker_server <port> <n> <cycles> <device> [<device> ...]
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <iostream>
#include <string>
#include <vector>

#include "igtlMath.h"
#include "igtlServerSocket.h"
#include "igtlTransformMessage.h"

int main(int argc, char* argv[]) {
  if (argc < 5) {
    std::cerr << "Usage: " << argv[0] << " <port> <n> <cycles> <device> [<device> ...]" << std::endl;
    return 2;
  }
  int port = std::atoi(argv[1]);
  int n = std::atoi(argv[2]);
  int cycles = std::atoi(argv[3]);
  std::vector<std::string> devices(argv + 4, argv + argc);

  igtl::ServerSocket::Pointer server = igtl::ServerSocket::New();
  if (server->CreateServer(port) < 0) {
    std::cerr << "cannot create a server socket" << std::endl;
    return 1;
  }
  std::printf("PORT %d\n", server->GetServerPort());
  std::fflush(stdout);

  igtl::TransformMessage::Pointer msg = igtl::TransformMessage::New();
  int k = 0;
  for (int c = 0; c < cycles; c++) {
    igtl::Socket::Pointer socket;
    while (socket.IsNull()) socket = server->WaitForConnection(1000);
    for (int i = 0; i < n; i++, k++) {
      float axis[3] = {0.48f, -0.6f, 0.64f};
      float a = 0.3f * k;
      float q[4] = {std::sin(a / 2) * axis[0], std::sin(a / 2) * axis[1], std::sin(a / 2) * axis[2],
                    std::cos(a / 2)};  // igtl order: x, y, z, w
      igtl::Matrix4x4 m;
      igtl::QuaternionToMatrix(q, m);
      m[0][3] = 50.0f * std::cos(0.2f * k);
      m[1][3] = 50.0f * std::sin(0.2f * k);
      m[2][3] = 10.0f + k;
      const std::string& dev = devices[k % devices.size()];
      msg->SetDeviceName(dev.c_str());
      msg->SetMatrix(m);
      msg->Pack();
      socket->Send(msg->GetPackPointer(), msg->GetPackSize());
      std::printf("SENT %s", dev.c_str());
      for (int r = 0; r < 3; r++)
        for (int j = 0; j < 4; j++) std::printf(" %.9g", m[r][j]);
      std::printf("\n");
      std::fflush(stdout);
    }
    std::printf("CYCLE %d\n", c);
    std::fflush(stdout);
    socket->CloseSocket();
  }
  server->CloseSocket();
  return 0;
}
