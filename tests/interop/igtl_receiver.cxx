// Connects to an OpenIGTLink server, receives N messages, prints each one decoded by the
// reference library, one line per message (values with 9 significant digits, exact float32):
//   TRANSFORM <device> <sec> <frac> m00 m01 m02 m03 m10 ... m23
//   POLYDATA <device> <npoints> x y z ... LINES <nlines> <n> i... ATTR <nattr> <name> <type> <ncomp> <size> v...
//   POINT <device> <n> <name> <group> r g b a x y z radius <owner> ...
//   STRING <device> <encoding> <text>
//   STATUS <device> <code> <subcode> <error_name> <status_string>
//   OTHER <device> <type>
// A message whose CRC check fails prints "CRCFAIL <type> <device>".
// Usage: igtl_receiver <host> <port> <n_messages>
#include <cstdio>
#include <cstdlib>
#include <iostream>
#include <list>
#include <string>
#include <vector>

#include "igtlClientSocket.h"
#include "igtlMessageHeader.h"
#include "igtlPointMessage.h"
#include "igtlPolyDataMessage.h"
#include "igtlStatusMessage.h"
#include "igtlStringMessage.h"
#include "igtlTransformMessage.h"

static void printFloat(float v) { std::printf(" %.9g", v); }

template <class T>
static bool receiveBody(igtl::Socket* socket, igtl::MessageHeader* header, T& msg) {
  msg->SetMessageHeader(header);
  msg->AllocatePack();
  socket->Receive(msg->GetPackBodyPointer(), msg->GetPackBodySize());
  int c = msg->Unpack(1);
  if (!(c & igtl::MessageHeader::UNPACK_BODY)) {
    std::printf("CRCFAIL %s %s\n", header->GetDeviceType(), header->GetDeviceName());
    return false;
  }
  return true;
}

static void printCells(const char* label, igtl::PolyDataCellArray* cells) {
  unsigned int n = cells ? cells->GetNumberOfCells() : 0;
  std::printf(" %s %u", label, n);
  for (unsigned int i = 0; i < n; i++) {
    std::list<igtlUint32> cell;
    cells->GetCell(i, cell);
    std::printf(" %zu", cell.size());
    for (std::list<igtlUint32>::iterator it = cell.begin(); it != cell.end(); ++it)
      std::printf(" %u", *it);
  }
}

int main(int argc, char* argv[]) {
  if (argc != 4) {
    std::cerr << "Usage: " << argv[0] << " <host> <port> <n_messages>" << std::endl;
    return 2;
  }
  igtl::ClientSocket::Pointer socket = igtl::ClientSocket::New();
  if (socket->ConnectToServer(argv[1], std::atoi(argv[2])) != 0) {
    std::cerr << "cannot connect to " << argv[1] << ":" << argv[2] << std::endl;
    return 1;
  }
  std::printf("CONNECTED\n");
  std::fflush(stdout);
  int n_messages = std::atoi(argv[3]);
  igtl::MessageHeader::Pointer header = igtl::MessageHeader::New();
  for (int k = 0; k < n_messages; k++) {
    header->InitPack();
    int r = socket->Receive(header->GetPackPointer(), header->GetPackSize());
    if (r != header->GetPackSize()) {
      std::printf("CLOSED\n");
      break;
    }
    header->Unpack();
    igtlUint32 sec, frac;
    header->GetTimeStamp(&sec, &frac);
    std::string type = header->GetDeviceType();
    const char* dev = header->GetDeviceName();
    if (type == "TRANSFORM") {
      igtl::TransformMessage::Pointer m = igtl::TransformMessage::New();
      if (!receiveBody(socket, header, m)) continue;
      igtl::Matrix4x4 mat;
      m->GetMatrix(mat);
      std::printf("TRANSFORM %s %u %u", dev, sec, frac);
      for (int i = 0; i < 3; i++)
        for (int j = 0; j < 4; j++) printFloat(mat[i][j]);
      std::printf("\n");
    } else if (type == "POLYDATA") {
      igtl::PolyDataMessage::Pointer m = igtl::PolyDataMessage::New();
      if (!receiveBody(socket, header, m)) continue;
      igtl::PolyDataPointArray* pts = m->GetPoints();
      int np = pts ? pts->GetNumberOfPoints() : 0;
      std::printf("POLYDATA %s %d", dev, np);
      for (int i = 0; i < np; i++) {
        igtlFloat32 p[3];
        pts->GetPoint(i, p);
        printFloat(p[0]); printFloat(p[1]); printFloat(p[2]);
      }
      printCells("LINES", m->GetLines());
      printCells("VERTICES", m->GetVertices());
      int na = m->GetNumberOfAttributes();
      std::printf(" ATTR %d", na);
      for (int a = 0; a < na; a++) {
        igtl::PolyDataAttribute* att = m->GetAttribute(a);
        unsigned int nc = att->GetNumberOfComponents(), size = att->GetSize();
        std::printf(" %s %d %u %u", att->GetName(), att->GetType(), nc, size);
        std::vector<igtlFloat32> data(nc * size);
        att->GetData(data.data());
        for (size_t i = 0; i < data.size(); i++) printFloat(data[i]);
      }
      std::printf("\n");
    } else if (type == "POINT") {
      igtl::PointMessage::Pointer m = igtl::PointMessage::New();
      if (!receiveBody(socket, header, m)) continue;
      int n = m->GetNumberOfPointElement();
      std::printf("POINT %s %d", dev, n);
      for (int i = 0; i < n; i++) {
        igtl::PointElement::Pointer e;
        m->GetPointElement(i, e);
        igtlUint8 rgba[4];
        igtlFloat32 pos[3];
        e->GetRGBA(rgba);
        e->GetPosition(pos);
        std::printf(" %s %s %u %u %u %u", e->GetName(), e->GetGroupName()[0] ? e->GetGroupName() : "-",
                    rgba[0], rgba[1], rgba[2], rgba[3]);
        printFloat(pos[0]); printFloat(pos[1]); printFloat(pos[2]);
        printFloat(e->GetRadius());
        std::printf(" %s", e->GetOwner()[0] ? e->GetOwner() : "-");
      }
      std::printf("\n");
    } else if (type == "STRING") {
      igtl::StringMessage::Pointer m = igtl::StringMessage::New();
      if (!receiveBody(socket, header, m)) continue;
      std::printf("STRING %s %u %s\n", dev, m->GetEncoding(), m->GetString());
    } else if (type == "STATUS") {
      igtl::StatusMessage::Pointer m = igtl::StatusMessage::New();
      if (!receiveBody(socket, header, m)) continue;
      std::printf("STATUS %s %d %lld %s %s\n", dev, m->GetCode(), (long long)m->GetSubCode(),
                  m->GetErrorName(), m->GetStatusString());
    } else {
      socket->Skip(header->GetBodySizeToRead(), 0);
      std::printf("OTHER %s %s\n", dev, type.c_str());
    }
    std::fflush(stdout);
  }
  socket->CloseSocket();
  return 0;
}
